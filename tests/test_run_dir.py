"""Run directories read back: a follower whose agent logged no step is reported as NaN."""
import math

import pytest

from bridge.run_dir import _series_or_empty
from bridge.series import CSV_COLUMNS, EmptySeries, read_series


def test_a_header_only_series_is_a_nan_row_for_the_record_and_an_error_for_read_series(tmp_path):
    path = tmp_path / "agent46.csv"
    path.write_text(",".join(CSV_COLUMNS) + "\n")
    with pytest.raises(EmptySeries, match="no row"):
        read_series(path)
    stub = _series_or_empty(path)
    assert set(stub) >= set(CSV_COLUMNS)
    assert stub["t_s"].tolist() == [0.0] and math.isnan(stub["p_x"][0]) and stub["stamp_ms"][0] == -1.0


def test_a_file_that_is_not_a_series_still_fails(tmp_path):
    path = tmp_path / "agent1.csv"
    path.write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="missing columns"):
        _series_or_empty(path)
