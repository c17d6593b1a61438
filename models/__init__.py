"""Component library and the paper's systems, imported as ``cosim.models``."""

from cosim.models import components, dampers, mechanisms, paper
from cosim.models.paper import SYSTEMS

__all__ = ["components", "dampers", "mechanisms", "paper", "SYSTEMS", "get_system"]


def get_system(name: str, **kw):
    """Build one of the paper's systems by name (see ``SYSTEMS``)."""
    from cosim.errors import ParameterError

    try:
        factory = SYSTEMS[name]
    except KeyError:
        raise ParameterError(
            f"system {name!r} is unknown; accepted: {', '.join(SYSTEMS)}"
        ) from None
    return factory(**kw)
