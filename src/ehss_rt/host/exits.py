"""How an `ehss-host` command ends: its exit status, and leaving the axis safe.

Exit statuses (also in `ehss-host --help` and docs/host-app.md):

    0    done: every sample recorded, the axis never faulted
    1    samples lost: the recording is incomplete (counted, never hidden)
    2    usage error, bad input, or a command the service refused (nothing moved)
    3    the axis faulted during the command (the fault's code, message, period printed)
    4    the service was lost: no reply, telemetry stopped, or the claim was lost
    130  interrupted (SIGINT, Ctrl-C); 143: terminated (SIGTERM)

A command that moves the axis leaves it through `leave`: before it gives the claim back
it stops the motion and holds (``--on-exit hold``) or also deactivates, valve null
(``--on-exit deactivate``, the default), on every way out: the end, Ctrl-C, SIGTERM, an
exception, a refused command. It says what it did. The service does not rely on it: a
commander that releases, disconnects or goes silent while the axis moves leaves it
holding, or deactivated, by the service's own ``[channel] on_commander_lost``.
"""

from __future__ import annotations

import contextlib
import signal
import sys
from collections.abc import Iterator
from typing import Any

from ehss_rt.channel.client import ChannelError, Client

OK = 0
SAMPLES_LOST = 1
REFUSED = 2
FAULTED = 3
LINK_LOST = 4
INTERRUPTED = 130  # 128 + SIGINT
TERMINATED = 143  # 128 + SIGTERM

EXIT_STATUSES = {
    OK: "done: every sample recorded, the axis never faulted",
    SAMPLES_LOST: "samples lost (the recording is incomplete)",
    REFUSED: "usage error, bad input, or a command the service refused",
    FAULTED: "the axis faulted (code, message and period printed)",
    LINK_LOST: "the service was lost (no reply, telemetry stopped, claim lost)",
    INTERRUPTED: "interrupted by SIGINT (Ctrl-C)",
    TERMINATED: "terminated by SIGTERM",
}
ON_EXIT = ("hold", "deactivate")
# codes of a ChannelError that mean "the link, not the request" (client.py: timeout)
LINK_CODES = frozenset({"timeout", "not_claimed", "busy", "not_running"})


class Interrupted(BaseException):
    """SIGINT or SIGTERM arrived (a BaseException, as KeyboardInterrupt: a generic
    `except Exception` does not swallow it)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    @property
    def status(self) -> int:
        return 128 + self.signum


def exit_epilog() -> str:
    return "exit statuses:\n" + "\n".join(f"  {k:<4} {v}" for k, v in EXIT_STATUSES.items())


def status_of(exc: ChannelError) -> int:
    """The exit status for a ChannelError: a lost link, or a refusal."""
    return LINK_LOST if exc.code in LINK_CODES else REFUSED


@contextlib.contextmanager
def signals_raise() -> Iterator[None]:
    """SIGINT and SIGTERM raise Interrupted in the main thread while inside."""

    def on_signal(signum: int, _frame: object) -> None:
        raise Interrupted(signum)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@contextlib.contextmanager
def signals_deferred() -> Iterator[list[int]]:
    """While leaving: a signal is noted (and said), not raised, so the leave completes."""
    got: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        got.append(signum)
        print("ehss-host: making the axis safe first, a moment", file=sys.stderr, flush=True)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield got
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def leave(client: Client, on_exit: str, why: str) -> dict[str, Any]:
    """Stop the motion, then hold or deactivate (on_exit), then release the claim.

    Never raises: each step that fails is said in the result, whose `said` is one line
    for the operator. The service makes a lost commander's axis safe by itself, so a
    leave that cannot reach it says so and what the service does instead."""
    did: list[str] = []
    problems: list[str] = []
    codes: list[str] = []  # of the steps that failed
    with signals_deferred():
        try:
            st = client.status()
            state = str(st.get("state"))
            if state == "active":
                client.request("stop")  # the motion ends: hold where the reference is
                did.append("stopped the motion")
                if on_exit == "deactivate":
                    client.request("deactivate")
                    did.append("deactivated the axis (valve null)")
                else:
                    x = client.status().get("reference", {}).get("hold_x")
                    did.append("the axis holds" + (f" at {x * 1e3:.3f} mm" if x is not None
                                                   else ""))
            else:
                did.append(f"the axis is {'in ' if state == 'fault' else ''}{state}" + (
                    f" ({(st.get('fault') or {}).get('code')})" if state == "fault" else ""))
        except ChannelError as exc:
            problems.append(f"{exc.code}: {exc.message}")
            codes.append(exc.code)
        try:
            client.release()
            did.append("released the claim")
        except ChannelError as exc:
            problems.append(f"release: {exc.code}: {exc.message}")
            codes.append(exc.code)
    said = f"on exit ({why}, --on-exit {on_exit}): " + ", ".join(did or ["nothing done"])
    if codes and all(c == "not_claimed" for c in codes):
        said += ("; the claim was already lost: the service made the axis safe by itself "
                 "([channel] on_commander_lost)")
    elif problems:
        said += ("; could not reach the service (" + "; ".join(problems) + "): it holds "
                 "or deactivates the axis by itself once the claim is lost "
                 "([channel] on_commander_lost)")
    return {"why": why, "on_exit": on_exit, "did": did, "problems": problems, "said": said}


__all__ = ["EXIT_STATUSES", "FAULTED", "INTERRUPTED", "LINK_LOST", "OK", "ON_EXIT", "REFUSED",
           "SAMPLES_LOST", "TERMINATED", "Interrupted", "exit_epilog", "leave",
           "signals_raise", "status_of"]
