"""Errors of the hook domain.

Every error the hook simulator raises derives from :class:`HookDomainError`, and also from the
built-in exception a caller would naturally catch (``KeyError`` for an unknown name,
``ValueError`` for a bad configuration value, ``RuntimeError`` for a simulation that went wrong).
Messages name the offending value and what was expected.
"""

from __future__ import annotations

__all__ = [
    "AgentMismatchWarning",
    "HookDomainError",
    "InvalidConfigError",
    "RenderingUnavailableError",
    "SimulationUnstableError",
    "TangleGenerationError",
    "UnknownTaskError",
]


class HookDomainError(Exception):
    """Base class of every error raised by ``domains.hooks``."""


class UnknownTaskError(HookDomainError, KeyError):
    """A task name (``"3C"``...) or hook type that does not exist."""

    def __str__(self) -> str:  # KeyError would otherwise print the message in quotes
        return str(self.args[0]) if self.args else ""


class InvalidConfigError(HookDomainError, ValueError):
    """A configuration value outside what the simulator supports."""


class SimulationUnstableError(HookDomainError, RuntimeError):
    """The simulation produced non-finite values, warnings, or deep penetration."""


class TangleGenerationError(HookDomainError, RuntimeError):
    """No acceptable tangled start was found within the allowed number of attempts."""


class RenderingUnavailableError(HookDomainError, RuntimeError):
    """An OpenGL rendering context could not be created (and no fallback applies)."""


class AgentMismatchWarning(UserWarning):
    """A trained agent is rolled out in an environment that differs from its training one in a
    way that is allowed (an experiment may want it) but changes what its outcomes mean."""
