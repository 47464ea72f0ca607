"""Error types and the process exit codes they map to.

Exit codes everywhere: 0 ok, 2 bad input, 3 infeasible design, 1 a bug.
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_BUG = 1
EXIT_BAD_INPUT = 2
EXIT_INFEASIBLE = 3


class DmuError(Exception):
    """Base class of the errors the CLI reports as one line (no traceback)."""

    exit_code = EXIT_BUG


class InputError(DmuError):
    """Bad user input: a scenario, a CSV file or a command-line value.

    Parameters
    ----------
    source : str
        The file (or ``"command line"``) the bad value came from.
    key : str or None
        The key, column or line that is wrong.
    reason : str
        Why it is wrong, in a few words.
    """

    exit_code = EXIT_BAD_INPUT

    def __init__(self, source: str, key: str | None, reason: str) -> None:
        self.source = str(source)
        self.key = key
        self.reason = reason
        where = f"{self.source}: {key}: " if key else f"{self.source}: "
        msg = where + reason
        # one line on stderr, whatever characters a bad key or file name holds
        if not msg.isprintable():
            msg = "".join(ch if ch.isprintable() else ch.encode("unicode_escape").decode("ascii") for ch in msg)
        super().__init__(msg)


class ScenarioError(InputError):
    """A scenario file that cannot be turned into a valid parameter set."""


class ModelError(DmuError):
    """A model that cannot be analysed (singular mass matrix, no equilibrium)."""

    exit_code = EXIT_BAD_INPUT


class IntegratorError(ModelError):
    """The integrator could not advance (CVODES ``CV_TOO_MUCH_WORK``, ``CV_RHSFUNC_FAIL``, ...).

    The message names the likely cause (a stiff gain, an overflowing value);
    ``flag`` is CVODES's return flag and ``t`` the time, s.
    """

    def __init__(self, message: str, *, flag: str = "", t: float = float("nan")) -> None:
        super().__init__(message)
        self.flag = flag
        self.t = t


class InfeasibleDesign(DmuError):
    """A design problem without a solution under the stated limits."""

    exit_code = EXIT_INFEASIBLE


class UndersizedClutch(InfeasibleDesign):
    """A clutch whose static capacity at its maximum pressure is below the torque it must hold after lock-up:
    no schedule, gear or engagement time helps (the message carries its own verified remedies)."""
