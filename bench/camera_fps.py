"""Camera bench: JPEG encode cost, frames served to one and two grabbers, publish->grab latency.

Run ``python -m bench.camera_fps``. Everything runs on 127.0.0.1 against the
rig's CameraServer, read through drivers.camera.VideoCaptureGrabber (its own
MJPEG reader for http:// streams, which takes each frame's X-Timestamp; the
FFmpeg options below matter only for other stream URLs). It also measures what
the FFmpeg options and the grabber's ``latency_s`` margin bought: how many stale
probe frames an open returns with and without ``fflags;nobuffer``, and how often
the first frame delivered after a publish is still the previous frame.
Figures are printed (medians, p90); nothing is asserted.
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import threading
import time

import cv2
import numpy as np

from drivers import DriverError, DriverTimeout, registry
from drivers.camera import VideoCaptureGrabber
from drivers.camera.grabber import (
    FFMPEG_CAPTURE_OPTIONS_ENV,
    FFMPEG_LOW_LATENCY_OPTIONS,
)
from simrig.camera_server import CameraServer

log = logging.getLogger(__name__)

WIDTH, HEIGHT = 256, 192


def numbered_image(number: int, rng: np.random.Generator | None = None) -> np.ndarray:
    """A 256x192 BGR frame with ``number`` painted as 16 blocks, over mild texture if ``rng``."""
    image = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    if rng is not None:
        image[:] = rng.integers(0, 40, size=(HEIGHT, WIDTH, 3), dtype=np.uint8)
    for bit in range(16):
        if number >> bit & 1:
            row, column = divmod(bit, 4)
            image[row * 48 : (row + 1) * 48, column * 64 : (column + 1) * 64] = 255
    return image


def decode_number(image: np.ndarray) -> int:
    number = 0
    for bit in range(16):
        row, column = divmod(bit, 4)
        if image[row * 48 + 12 : row * 48 + 36, column * 64 + 16 : column * 64 + 48].mean() > 128:
            number |= 1 << bit
    return number


def percentile(values: list[float], fraction: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(fraction * len(ordered)))]


def ms(value: float) -> str:
    return f"{value * 1e3:7.2f} ms"


def bench_encode(repeats: int) -> None:
    rng = np.random.default_rng(1)
    scenes = {
        "blocks": numbered_image(0xA5A5),
        "textured": numbered_image(0xA5A5, rng),
        "noise (worst case)": rng.integers(0, 256, size=(HEIGHT, WIDTH, 3), dtype=np.uint8),
    }
    print(f"JPEG encode, 256x192, quality 90 (cv2.imencode, median of {repeats}):")
    for label, image in scenes.items():
        times, size = [], 0
        for _ in range(repeats):
            started = time.perf_counter()
            _ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])
            times.append(time.perf_counter() - started)
            size = len(encoded)
        print(f"  {label:20s} {ms(statistics.median(times))}  p90 {ms(percentile(times, 0.9))}  {size / 1024:6.1f} KiB")


def bench_fps(clients: int, seconds: float, publish_hz: float, max_fps: float = 30.0) -> None:
    """Frames each grabber reads per second while the world publishes at ``publish_hz`` (0: idle)."""
    with CameraServer(("left",), max_fps=max_fps) as server:
        server.publish("left", numbered_image(1))
        grabbers = [VideoCaptureGrabber(server.url("left"), name=f"client{i}") for i in range(clients)]
        stop = threading.Event()

        def world() -> None:
            number = 2
            while not stop.wait(1.0 / publish_hz):
                server.publish("left", numbered_image(number))
                number += 1

        publisher = threading.Thread(target=world, name="bench-world") if publish_hz > 0 else None
        try:
            if publisher:
                publisher.start()
            time.sleep(1.0)  # past the full-rate hold of the first frame, into steady state
            read_before = [g.stats()["frames_read"] for g in grabbers]
            served_before = server.stats()["cameras"]["left"]["served"]
            started = time.monotonic()
            time.sleep(seconds)
            elapsed = time.monotonic() - started
            rates = [(g.stats()["frames_read"] - before) / elapsed for g, before in zip(grabbers, read_before)]
            served = (server.stats()["cameras"]["left"]["served"] - served_before) / elapsed
        finally:
            stop.set()
            if publisher:
                publisher.join()
            for grabber in grabbers:
                grabber.close()
    load = f"world publishing at {publish_hz:.0f} Hz" if publish_hz > 0 else "scene static (keep-alive)"
    if max_fps != 30.0:
        load += f", max_fps {max_fps:.0f}"
    per_client = ", ".join(f"{rate:5.1f}" for rate in rates)
    print(f"  {clients} client(s), {load:44s}: read fps per client [{per_client}], served total {served:5.1f} fps")


def bench_latency(trials: int) -> None:
    """publish -> delivery of that frame, and publish -> grab(after=t) returning it."""
    rng = np.random.default_rng(2)
    with CameraServer(("left",), max_fps=30.0) as server:
        number = 1
        server.publish("left", numbered_image(number))
        strict = VideoCaptureGrabber(server.url("left"), name="no-margin", latency_s=0.0)
        default = VideoCaptureGrabber(server.url("left"), name="default-margin")
        try:
            delivery, grab_after, stale_first, wrong_default = [], [], 0, 0
            for _ in range(trials):
                time.sleep(float(rng.uniform(0.0, 0.06)))  # random phase against the stream's repeats
                number += 1
                t = time.monotonic()
                server.publish("left", numbered_image(number))
                # Delivery: first frame read after t that shows the new number (no margin).
                frame = strict.grab(after=t, timeout=3.0)
                if decode_number(frame.image) < number:
                    stale_first += 1  # the previous frame was still on its way at t
                    while decode_number(frame.image) < number:
                        frame = strict.grab(after=frame.capture_time, timeout=3.0)
                delivery.append(frame.capture_time - t)
                # What a controller gets: grab(after=t) with the default latency margin.
                frame = default.grab(after=t, timeout=3.0)
                grab_after.append(time.monotonic() - t)
                if decode_number(frame.image) < number:
                    wrong_default += 1
        finally:
            strict.close()
            default.close()
    print(f"publish -> grab latency over {trials} publishes (stream at max_fps 30, loopback):")
    print(f"  publish -> frame delivered by read():   median {ms(statistics.median(delivery))}  "
          f"p90 {ms(percentile(delivery, 0.9))}  max {ms(max(delivery))}")
    latency_s = (VideoCaptureGrabber.__init__.__kwdefaults__ or {})["latency_s"]
    print(f"  publish -> grab(after=t) returns (latency_s={latency_s}): "
          f"median {ms(statistics.median(grab_after))}  p90 {ms(percentile(grab_after, 0.9))}")
    print(f"  first frame read after t was the previous frame: {stale_first}/{trials} with latency_s=0, "
          f"{wrong_default}/{trials} with the default margin")


def bench_open(repeats: int) -> None:
    """Open time, probe-buffered frames with and without 'fflags;nobuffer', open-timeout honouring."""
    user_value = os.environ.get(FFMPEG_CAPTURE_OPTIONS_ENV)
    params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, 3000, cv2.CAP_PROP_READ_TIMEOUT_MSEC, 1000]
    print("Opening a stream (raw cv2.VideoCapture, CAP_FFMPEG):")
    try:
        for label, options in (("FFmpeg defaults", ""), (FFMPEG_LOW_LATENCY_OPTIONS, FFMPEG_LOW_LATENCY_OPTIONS),
                               ("fflags;nobuffer|flags;low_delay", "fflags;nobuffer|flags;low_delay")):
            os.environ[FFMPEG_CAPTURE_OPTIONS_ENV] = options
            open_times, stale_reads = [], []
            with CameraServer(("left",), max_fps=30.0, full_rate_hold_s=0.0) as server:
                for attempt in range(repeats):
                    server.publish("left", numbered_image(100 + attempt))
                    time.sleep(0.3)  # keep-alive phase only (5 fps)
                    started = time.monotonic()
                    capture = cv2.VideoCapture(server.url("left"), cv2.CAP_FFMPEG, params)
                    open_times.append(time.monotonic() - started)
                    server.publish("left", numbered_image(200 + attempt))
                    old = 0
                    for _ in range(4):  # frames published before the open was complete
                        ok, image = capture.read()
                        if ok and decode_number(image) == 100 + attempt:
                            old += 1
                        elif ok:
                            break
                    stale_reads.append(old)
                    capture.release()
            print(f"  {label:34s} open median {ms(statistics.median(open_times))}; "
                  f"pre-open frames returned first: {statistics.mean(stale_reads):.1f} per open "
                  f"(one is the frame current at open; more are probe leftovers)")
    finally:
        if user_value is None:
            os.environ.pop(FFMPEG_CAPTURE_OPTIONS_ENV, None)
        else:
            os.environ[FFMPEG_CAPTURE_OPTIONS_ENV] = user_value
    with CameraServer(("silent",)) as server:
        for timeout in (0.5, 2.0):
            started = time.monotonic()
            try:
                VideoCaptureGrabber(server.url("silent"), name="silent", open_timeout_s=timeout).close()
            except DriverError as exc:
                outcome = "DriverTimeout" if isinstance(exc, DriverTimeout) else type(exc).__name__
            else:
                outcome = "opened?!"
            print(f"  camera that never sends a frame, open_timeout_s={timeout}: {outcome} after "
                  f"{time.monotonic() - started:.2f} s")


def bench_stereo(trials: int) -> None:
    with CameraServer(("left", "right"), max_fps=30.0) as server:
        for name in server.names:
            server.publish(name, numbered_image(1))
        stereo = registry.open_cameras({"interface": "videocapture", "left": server.url("left"),
                                        "right": server.url("right")})
        skews, took = [], []
        try:
            for index in range(trials):
                time.sleep(0.05)
                t = time.monotonic()
                server.publish("left", numbered_image(index + 2))
                server.publish("right", numbered_image(index + 2))
                pair = stereo.grab(after=t, timeout=3.0)
                took.append(time.monotonic() - t)
                skews.append(pair.skew_s)
        finally:
            stereo.close()
    print(f"Stereo grab(after=t) over {trials} pairs: skew median {ms(statistics.median(skews))} "
          f"p90 {ms(percentile(skews, 0.9))}; returns after median {ms(statistics.median(took))}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="measuring window of each fps run")
    parser.add_argument("--trials", type=int, default=200, help="publishes in the latency run")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    print(f"OpenCV {cv2.__version__}; {os.cpu_count()} CPUs")
    bench_encode(500)
    print("Frames per second (server max_fps 30, keep-alive 5 fps after a 0.5 s full-rate hold):")
    for clients in (1, 2):
        for publish_hz in (0.0, 60.0):
            bench_fps(clients, args.seconds, publish_hz)
    print("Capacity (max_fps raised, the world publishing as fast as it can ask):")
    for clients in (1, 2):
        bench_fps(clients, args.seconds, 1000.0, max_fps=1000.0)
    bench_latency(args.trials)
    bench_stereo(50)
    bench_open(5)


if __name__ == "__main__":
    main()
