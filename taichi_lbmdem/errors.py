"""User-facing errors: one line that names the parameter and the fix."""


class ConfigError(ValueError):
    """Bad input from a scene file, `--set` or the command line.

    The CLI prints ``error: <message>`` and exits with status 2, without a traceback.
    Messages should name the offending parameter and say what to change.
    """


class DivergenceError(RuntimeError):
    """A stability guard fired during the run (NaN, negative density, Mach too high)."""

    def __init__(self, step: int, check: str, advice: str):
        self.step = step
        self.check = check
        self.advice = advice
        super().__init__(f"diverged at step {step}: {check}; {advice}")
