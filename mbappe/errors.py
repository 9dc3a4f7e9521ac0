"""User-facing errors: the command line prints them as one line and exits with code 2."""


class MbappeError(Exception):
    """An error caused by the user's input (a file, a name, an option), not by a bug."""


class InputFileError(MbappeError):
    def __init__(self, path, problem: str):
        super().__init__(f"{path}: {problem}")
        self.path = path
        self.problem = problem
