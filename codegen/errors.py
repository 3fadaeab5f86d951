"""Errors that reach the user: each names the offending item and what to do."""


class NmpcError(Exception):
    """Base class of every error the tool reports to the user (no traceback in the CLI)."""


class ProblemError(NmpcError):
    """The problem description is malformed; raised at generation time."""


class UsageError(NmpcError):
    """A command-line or API argument is wrong (unknown scenario, bad option, missing file)."""


class BuildError(NmpcError):
    """Compiling the generated code or the harness failed."""
