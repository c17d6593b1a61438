"""The structures shared with the kernel come from one description (cosim.native.layout)."""

import ctypes as C
import re

from cosim.engines.kernel import layout


def _c_fields(header: str, struct: str) -> list[str]:
    chunks = header.split("typedef struct {")[1:]
    body = next(c for c in chunks if re.search(r"\n\} " + struct + ";", c))
    body = body.split("\n} " + struct + ";")[0]
    body = re.sub(r"/\*.*?\*/", "", body, flags=re.S)
    names = []
    for decl in body.split(";"):
        words = decl.strip().split(",")
        if not words[0]:
            continue
        first = words[0].split()[-1]
        for w in [first, *words[1:]]:
            names.append(re.sub(r"\[.*\]", "", w.strip().lstrip("*")))
    return names


def test_c_and_ctypes_declare_the_same_fields_in_order() -> None:
    header = layout.c_header()
    for struct, cls in layout.ctypes_structures().items():
        assert _c_fields(header, struct) == [f[0] for f in cls._fields_]


def test_fixed_arrays_have_the_declared_length() -> None:
    ctx = layout.ctypes_structures()["Ctx"]
    size = dict(ctx._fields_)
    assert size["cuts"]._length_ == layout.CONSTANTS["MAX_CUTS"]
    assert size["checks"]._length_ == layout.CONSTANTS["HASH_SIZE"]
    assert size["checks"]._type_ is C.c_void_p
