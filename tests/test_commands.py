"""The command table (``noviced.commands``) and what is generated from it: the README's
table, the daemon's validation, the client's subcommands, the observer's access rules;
and the client's output for people (``noviced.client``), pinned on fixed replies."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest

from noviced import commands
from noviced import config as configuration
from noviced.bus import CommandError, access_control_rules
from noviced.client import _parser, error_lines, format_status, main, outcome_line

README = Path(__file__).resolve().parents[1] / "README.md"


def test_the_readme_carries_the_generated_command_table():
    section = commands.readme_section(README.read_text())
    assert section is not None, "README.md lost its command table markers"
    assert section == commands.markdown_table(), "run: python -m noviced.commands --readme README.md"
    for verb in commands.VERBS:
        assert f"| `{verb.name}` |" in section


def test_rewriting_a_readme_replaces_only_the_table(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{commands.README_BEGIN}\nold table\n{commands.README_END}\nrest\n")
    assert commands.main(["--readme", str(readme)]) == 0
    text = readme.read_text()
    assert text.startswith("intro\n") and text.endswith(f"{commands.README_END}\nrest\n") and "old table" not in text
    assert commands.readme_section(text) == commands.markdown_table()
    readme.write_text("no markers")
    with pytest.raises(ValueError, match="markers"):
        commands.main(["--readme", str(readme)])


def test_validation_fills_defaults_and_resolves_ranges_from_the_configuration():
    cfg = configuration.default()
    assert commands.validate("train", {}, cfg) == {"networks": list(commands.NETWORKS), "reaching": 63,
                                                   "adjusting": 20, "turning": 12}
    assert commands.validate("adjust", {"method": "network"}, cfg) == {
        "method": "network", "threshold_mm": cfg.controller.adjust_threshold_mm, "max_steps": 12}
    limit = cfg.devices.base.max_move_mm
    assert commands.validate("move", {"mm": -limit}, cfg) == {"mm": -limit}
    _lo, hi = cfg.devices.arm.gripper_mm
    assert commands.validate("grip", {"mm": hi}, cfg) == {"mm": float(hi)}
    assert commands.validate("joints", {"deg": [0, 1, 2, 3, 4]}, cfg) == {"deg": [0.0, 1.0, 2.0, 3.0, 4.0]}
    assert commands.validate("cancel", {}, cfg) == {}


@pytest.mark.parametrize("verb, args, code, words", [
    ("move", {"mm": "far"}, "bad_args", "mm must be a number"),
    ("move", {}, "bad_args", "mm is required"),
    ("move", {"mm": 1e9}, "out_of_range", "out of range"),
    ("move", {"mm": 10, "speed": 3}, "bad_args", "unknown argument(s) speed"),
    ("move", {"mm": True}, "bad_args", "must be a number"),
    ("move", {"mm": float("nan")}, "bad_args", "must be a number"),
    ("grip", {"mm": -5}, "out_of_range", "mm = -5 is out of range 0..75 mm"),
    ("joints", {"deg": [0, 90]}, "bad_args", "list of 5 numbers"),
    ("train", {"networks": ["walking"]}, "bad_args", "unknown networks walking"),
    ("train", {"networks": []}, "bad_args", "list of names"),
    ("train", {"reaching": 7}, "out_of_range", "reaching = 7 is out of range 8..500"),
    ("train", {"reaching": 8.5}, "bad_args", "must be an integer"),
    ("adjust", {"method": "magic"}, "bad_args", "heuristic, network"),
    ("status", {"verbose": True}, "bad_args", "known: none"),
    ("cancel", {"job": 0}, "out_of_range", "job = 0"),
])
def test_validation_refuses_naming_what_was_wrong(verb, args, code, words):
    with pytest.raises(CommandError) as refused:
        commands.validate(verb, args, configuration.default())
    assert refused.value.code == code and words in refused.value.message, refused.value
    assert refused.value.message.startswith(f"{verb}: ")


def test_every_error_code_a_verb_declares_is_explained():
    for verb in commands.VERBS:
        for code in verb.error_codes():
            assert code in commands.ERROR_TEXT or code.endswith("_failed"), (verb.name, code)


@pytest.mark.parametrize("argv, verb, args", [
    (["move", "100"], "move", {"mm": 100.0}),
    (["move", "-25.5"], "move", {"mm": -25.5}),
    (["turn", "5"], "turn", {"deg": 5.0}),
    (["joints", "1", "2", "3", "4", "5"], "joints", {"deg": [1.0, 2.0, 3.0, 4.0, 5.0]}),
    (["train"], "train", {}),
    (["train", "--networks", "adjusting", "--adjusting", "5"], "train", {"networks": ["adjusting"], "adjusting": 5}),
    (["adjust", "--method", "network", "--threshold-mm", "3", "--max-steps", "4"], "adjust",
     {"method": "network", "threshold_mm": 3.0, "max_steps": 4}),
    (["parallel", "--max-turns", "2"], "parallel", {"max_turns": 2}),
    (["cancel", "--job", "7"], "cancel", {"job": 7}),
    (["dock"], "dock", {}),
])
def test_the_clients_subcommands_are_the_table(argv, verb, args):
    parsed = _parser().parse_args(argv)
    assert parsed.verb == verb and commands.arguments_from(parsed) == args
    commands.validate(verb, commands.arguments_from(parsed), configuration.default())  # and the daemon accepts it


def test_the_clients_help_names_every_verb_and_its_units(capsys):
    with pytest.raises(SystemExit):
        _parser().parse_args(["--help"])
    text = capsys.readouterr().out
    for verb in commands.VERBS:
        assert verb.name in text
    with pytest.raises(SystemExit):
        _parser().parse_args(["move", "--help"])
    text = capsys.readouterr().out
    assert "distance (- backwards), mm" in text and "devices.base.max_move_mm" in text


def test_usage_errors_exit_2_before_any_connection():
    err = io.StringIO()
    assert main(["joints", "1", "2"], io.StringIO(), err) == 2
    assert main(["adjust", "--method", "magic"], io.StringIO(), io.StringIO()) == 2


def test_the_observer_may_query_the_observer_verbs_of_the_table_and_the_job_records():
    rules = access_control_rules("r", ["alice"], ["bob"], observer_verbs=commands.observer_verbs())
    queries = next(rule for rule in rules["rules"] if rule["id"] == "observer-query-status")
    assert commands.observer_verbs() == ("status",)
    assert queries["key_exprs"] == ["novice/r/cmd/status", "novice/r/job/**"]


# -- the client's output for people ---------------------------------------------------------------------

NOW = 1_800_000_000.0
STATUS = {
    "ok": True, "robot": "novice", "phase": "ready", "estopped": False, "held": None,
    "job": {"id": 4, "name": "dock", "state": "running", "created": NOW - 42, "started": NOW - 41, "ended": None,
            "progress": {"step": 7, "operation": "parallel", "step_ok": True, "reason": ""}, "progress_count": 7},
    "devices": {"base": {"state": "up", "since": NOW - 300},
                "arm": {"state": "down", "since": NOW - 12, "error": "no reply to STATUS", "failures": 3,
                        "retry_in_s": 2.0},
                "cameras": {"state": "up", "since": NOW - 299}},
    "networks_loaded": True,
    "loop": {"period_s": 0.02, "iterations": 15000, "overruns": 2, "recent_late_p50_s": 0.0001,
             "recent_late_p99_s": 0.0012},
    "rig": {"pid": 1234, "control": "http://127.0.0.1:8123"},
}


def test_status_for_people():
    assert format_status(STATUS, now=NOW).splitlines() == [
        "noviced 'novice': ready",
        "  hold:      none",
        "  job:       dock (job 4) running, running for 41 s; step 7 parallel ok",
        "  networks:  loaded",
        "  devices:   base     up for 5 min 0 s",
        "             arm      down for 12 s (no reply to STATUS; 3 failed attempts, next in 2.0 s)",
        "             cameras  up for 4 min 59 s",
        "  loop:      50 Hz, 15000 ticks, 2 overruns; late p50 0.1 ms, p99 1.2 ms",
        "  rig:       pid 1234, control http://127.0.0.1:8123",
    ]
    stopped = dict(STATUS, estopped=True, held="the e-stop", rig=None, networks_loaded=False,
                   job=dict(STATUS["job"], state="estopped", ended=NOW - 3,
                            error={"code": "estopped", "message": "dock was stopped by the e-stop"}))
    text = format_status(stopped, now=NOW)
    assert text.splitlines()[0] == "noviced 'novice': ready, E-STOPPED (`novice reset` clears it)"
    assert "  hold:      the e-stop" in text and "rig:" not in text and "not loaded" in text
    assert "dock (job 4) estopped, ended 3 s ago; step 7 parallel ok; estopped: dock was stopped by the e-stop" in text


def test_a_dock_ends_with_one_outcome_line():
    reply = {"ok": True, "docked": True, "reason": "grasped and raised", "navigated": False, "elapsed_s": 41.25,
             "driven_mm": 1040.0, "first_reach_error_px": 6.14, "final_error_px": 1.2, "adjust_steps": 3,
             "reach_attempts": 1, "corrective_rotations": 2, "steps": [{"operation": "center"}] * 30,
             "job": {"id": 4, "name": "dock", "state": "done"}}
    assert outcome_line("dock", reply) == (
        "dock (job 4) done: grasped and raised; 41.2 s wall, 1.04 m driven, first reach 6.1 px, "
        "3 adjusting steps, 2 corrective rotations")
    assert outcome_line("dock", dict(reply, navigated=True, first_reach_error_px=None)).endswith(
        "first reach n/a, 3 adjusting steps, 2 corrective rotations, navigated round the table")


def test_other_outcomes_and_errors_for_people():
    job = {"id": 9, "name": "move", "state": "done"}
    assert outcome_line("move", {"ok": True, "odometry": {"x_mm": 150.04, "y_mm": -0.5, "heading_deg": 0.1},
                                 "job": job}) == "move (job 9) done: odometry x 150.0 mm, y -0.5 mm, heading 0.10 deg"
    assert outcome_line("grip", {"ok": True, "gripper_mm": 40, "job": dict(job, id=10)}) == \
        "grip (job 10) done: gripper 40.0 mm"
    assert outcome_line("train", {"ok": True, "networks": ["adjusting"], "job": dict(job, id=11), "reports": [
        {"procedure": "adjusting", "samples": 5, "wanted": 5, "motions": 11}]}) == \
        "train (job 11) done: trained adjusting (adjusting 5/5 samples in 11 motions)"
    assert outcome_line("reset", {"ok": True, "estopped": False}).startswith("reset: the e-stop")
    # The bumper stop's error says what this client can do, not a wire command.
    lines = error_lines({"code": "fault", "message": "the labmate has a latched fault (bumper) that blocks motion"})
    assert lines[0] == "novice: fault: the labmate has a latched fault (bumper) that blocks motion"
    assert lines[1] == "novice: `novice reset` clears the latched fault (move away from what was hit first)"
    assert "CLEAR_FAULTS" not in "".join(lines)
    assert error_lines({"code": "busy", "message": "another job is running: dock (job 4)"})[1] == \
        "novice: `novice status` shows the job; `novice cancel` stops it"
    assert error_lines({"code": "out_of_range", "message": "x"}) == ["novice: out_of_range: x"]
    json.dumps(STATUS)  # the fixture is a reply a daemon could send
