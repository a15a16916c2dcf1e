"""The project's input errors: each str() is one line naming the field or file and the problem."""


class InputError(ValueError):
    """Bad input (config, results file, option, CSV); the CLI prints it as one line and exits 2."""
