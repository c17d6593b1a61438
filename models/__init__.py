"""Component library and the paper's systems, imported as ``cosim.models``."""

from cosim.models import components, dampers, mechanisms, paper
from cosim.models.files import load
from cosim.models.paper import SYSTEMS

__all__ = ["components", "dampers", "mechanisms", "paper", "SYSTEMS", "get_system", "load"]


def get_system(name: str, **kw):
    """Build one of the paper's systems by name (see ``SYSTEMS``), or load a model file.

    A ``name`` ending in ``.toml`` is read as a model file (see `cosim.models.files`);
    keyword arguments are then refused: change the file or use ``with_parameters``.
    """
    from cosim.errors import ParameterError

    if str(name).endswith(".toml"):
        if kw:
            raise ParameterError(
                f"system {name!r} is a model file; options {', '.join(kw)} are not accepted"
            )
        from cosim.calibration import is_override_file, load_override_file

        # A fitted model (cosim calibrate): a base system and parameter values.
        return load_override_file(name) if is_override_file(name) else load(name)
    try:
        factory = SYSTEMS[name]
    except KeyError:
        raise ParameterError(
            f"system {name!r} is unknown; accepted: {', '.join(SYSTEMS)}"
        ) from None
    return factory(**kw)
