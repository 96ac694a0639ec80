"""gam's core: general affordances over arbitrary measurements (domain-free)."""

from affordance.errors import AffordanceError
from affordance.measurements import Measurement

__all__ = ["AffordanceError", "Measurement"]
__version__ = "0.1.0"
