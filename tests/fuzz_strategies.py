"""Hypothesis strategies and checks shared by tests/test_fuzz_readers.py.

Every reader is held to one contract: return valid data, or raise a
:class:`usdjaw.errors.UsdjawError` whose message names the file. Any other
exception type (TypeError, OverflowError, RecursionError, a zlib or pxr
error, ...) is a bug, and so is NaN or garbage accepted silently.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

from hypothesis import strategies as st

from usdjaw.errors import UsdjawError

_counter = itertools.count()


def fresh(folder: Path, suffix: str) -> Path:
    """A new file name in ``folder`` (hypothesis examples share one folder; USD caches layers by path)."""
    return folder / f"case{next(_counter):06d}{suffix}"


def read_or_refuse(reader, path: Path, *args, **kwargs):
    """``reader(path)``; None when it refused with a UsdjawError naming the file, else what it returned.

    Any other exception propagates, so hypothesis reports and shrinks it.
    """
    try:
        return reader(path, *args, **kwargs)
    except UsdjawError as exc:
        assert str(path) in str(exc), f"the message does not name the file {path}: {exc}"
        return None


# ----------------------------------------------------------------------------- values
#: Numbers a hand-edited JSON file or a broken writer may hold.
nasty_numbers = st.one_of(
    st.integers(),
    st.integers(min_value=10**300, max_value=10**400),  # beyond float64: json reads an int
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -0.0, 1e-320, 1e308, -1e308, 1e300, 5e3, 2e4, 1e5, 10**30]),
)

json_scalars = st.one_of(st.none(), st.booleans(), nasty_numbers, st.text(max_size=8))

#: Any JSON value (NaN and Infinity too: Python's json writes and reads them).
json_values = st.recursive(
    json_scalars,
    lambda children: st.one_of(
        st.lists(children, max_size=5),
        st.dictionaries(st.text(max_size=12), children, max_size=5),
    ),
    max_leaves=20,
)

#: A value that replaces a valid one.
replacement_values = st.one_of(
    json_scalars,
    st.lists(nasty_numbers, max_size=5),
    st.lists(st.lists(nasty_numbers, max_size=5), max_size=5),
    st.just([1, 2]),
    st.just(["1", "2", "3"]),
    st.just([True, False, True]),
    st.just({}),
    st.just([]),
)


def finite(x) -> bool:
    return all(math.isfinite(v) for v in x)


def holds_contract(folder: Path, suffix: str, content: bytes | str, reader, check, *args, **kwargs) -> None:
    """Write ``content`` to a fresh file; ``reader`` refuses it properly, or ``check`` passes on what it read."""
    path = fresh(folder, suffix)
    path.write_bytes(content if isinstance(content, bytes) else content.encode("utf-8"))
    out = read_or_refuse(reader, path, *args, **kwargs)
    if out is not None:
        check(out)
