"""Design errors, importable without cvxpy (the command line catches them for every command)."""


class DesignError(Exception):
    """A design request that cannot be answered; the message is one line for the user."""


class InfeasibleError(DesignError):
    pass


class SolverFailure(DesignError):
    pass
