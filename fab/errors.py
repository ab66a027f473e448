"""The one error type the operator sees: what file, what is wrong, what to do."""


class FabError(Exception):
    """Bad input or a request the printer cannot meet.

    The CLI prints it as one line and exits with status 2; the TUI shows it as a message.
    ``path`` names the file (or option) at fault, ``problem`` says what is wrong and, where it
    helps, what to do about it.
    """

    exit_status = 2

    def __init__(self, path, problem: str):
        self.path = str(path) if path is not None else None
        self.problem = problem
        super().__init__(f"{self.path}: {problem}" if self.path else problem)


# Exit statuses of a print that did not finish (0 done, 1 internal error, 2 bad input).
EXIT_CANCELLED = 3  # stopped on purpose: Ctrl-C (cancel or emergency stop), or cancel at the printer
EXIT_PRINTER_FAULT = 4  # the printer reset, went away, stopped itself or stopped answering


class PrintStopped(FabError):
    """A print that ended before its last line; ``exit_status`` says why (cancel or fault)."""

    def __init__(self, path, problem: str, exit_status: int):
        super().__init__(path, problem)
        self.exit_status = exit_status
