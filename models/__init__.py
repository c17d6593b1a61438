"""Component library and the paper's systems, imported as ``cosim.models``."""

from pathlib import Path

from cosim.models import components, dampers, mechanisms, paper
from cosim.models.files import is_override_file, load
from cosim.models.paper import SYSTEMS

__all__ = [
    "components",
    "dampers",
    "mechanisms",
    "paper",
    "SYSTEMS",
    "get_system",
    "load",
    "load_override_file",
]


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
        # A fitted model (cosim calibrate): a base system and parameter values.
        return load_override_file(name) if is_override_file(name) else load(name)
    try:
        factory = SYSTEMS[name]
    except KeyError:
        raise ParameterError(
            f"system {name!r} is unknown; accepted: {', '.join(SYSTEMS)}"
        ) from None
    return factory(**kw)


def load_override_file(path: str | Path):
    """Build the system of an override file (``system`` and ``[parameters]``)."""
    import tomllib

    from cosim.errors import ParameterError

    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ParameterError(f"{p}: cannot be read as TOML ({exc})") from None
    unknown = sorted(set(data) - {"system", "parameters"})
    if unknown or not isinstance(data.get("system"), str):
        raise ParameterError(f"{p}: an override file has system = NAME and [parameters] only")
    base = data["system"]
    if base.endswith(".toml") and not Path(base).is_absolute():
        base = str(p.parent / base)
    params = data.get("parameters", {})
    if not isinstance(params, dict):
        raise ParameterError(f"{p}: parameters must be a table")
    return get_system(base).with_parameters(params)
