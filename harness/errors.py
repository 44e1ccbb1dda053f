"""The harness's exception root."""


class HarnessError(Exception):
    """The rig or a daemon the harness started did not do what was asked (the rig's control
    interface refused a request, a daemon did not become ready)."""
