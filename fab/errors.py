"""The one error type the operator sees: what file, what is wrong, what to do."""


class FabError(Exception):
    """Bad input or a request the printer cannot meet.

    The CLI prints it as one line and exits with status 2; the TUI shows it as a message.
    ``path`` names the file (or option) at fault, ``problem`` says what is wrong and, where it
    helps, what to do about it.
    """

    def __init__(self, path, problem: str):
        self.path = str(path) if path is not None else None
        self.problem = problem
        super().__init__(f"{self.path}: {problem}" if self.path else problem)
