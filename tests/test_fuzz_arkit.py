"""The Live Link Face reader under fuzzing: it returns a valid take or refuses naming the file (tests/fuzz_strategies.py)."""

from __future__ import annotations

import numpy as np
import pytest
from fuzz_strategies import holds_contract
from test_fuzz_readers import raw_bytes
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from usdjaw.io.arkit import LIVE_LINK_FACE_COLUMNS, read_arkit_take

pytestmark = pytest.mark.slow

FUZZ = settings(max_examples=150, derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

HEADER = ",".join(LIVE_LINK_FACE_COLUMNS)
ROW = "10:04:59:50.000,61," + ",".join(["0.25"] * (len(LIVE_LINK_FACE_COLUMNS) - 2))


def check_take(take) -> None:
    assert take.fps in (24.0, 25.0, 30.0, 48.0, 50.0, 60.0)
    assert len(take.frames) >= 1 and np.all(np.diff(take.frames) > 0)
    jaw = take.jaw()
    assert jaw.shape == (len(take.frames), 4) and np.isfinite(jaw).all()


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz_arkit")


@FUZZ
@given(raw=raw_bytes)
@example(raw=(HEADER + "\n" + ROW + "\n").encode() + b"\x00")
@example(raw=(HEADER + "\n\"" + "1" * 200_000 + "\n").encode())
def test_raw_bytes(folder, raw):
    holds_contract(folder, ".csv", raw, read_arkit_take, check_take)


@FUZZ
@given(rows=st.lists(st.text(alphabet="0123456789:.;,-+eEnaif \t", max_size=80), max_size=6))
def test_rows_after_a_valid_header(folder, rows):
    holds_contract(folder, ".csv", "\n".join([HEADER, ROW, *rows]) + "\n", read_arkit_take, check_take)


@FUZZ
@given(cell=st.sampled_from(["", " ", "1_0", "0x1", "1e999", "-inf", "NaN", "½", "１", "1,5"]),
       column=st.integers(0, len(LIVE_LINK_FACE_COLUMNS) - 1))
def test_one_bad_cell(folder, cell, column):
    cells = ROW.split(",")
    cells[column] = cell
    holds_contract(folder, ".csv", HEADER + "\n" + ",".join(cells) + "\n", read_arkit_take, check_take)
