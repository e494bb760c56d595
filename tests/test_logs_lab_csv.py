"""The lab's MATLAB-style CSV (issue 18): ``time, layout.data_offset, data[0]…data[92]`` (or 64 columns) is read
with the lab profiles without a topic map, exactly as the /data_log bags are."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from palletrone_logs import MappingError, load
from palletrone_logs.sources_native import Ros1BagSource


def lab_csv(bag: Path, out: Path, names: str = "data[{}]", time: str = "time") -> Path:
    """What the lab's scripts write for ``bag``: ``time`` in ns since the recording's start, then the data columns."""
    d = Ros1BagSource(bag).read({"/data_log": ["data"]})["/data_log"]
    m = d.fields["data"]
    cols: dict[str, object] = {time: d.log_time_ns - d.log_time_ns[0], "layout.data_offset": np.zeros(len(m), int)}
    cols.update({names.format(i): m[:, i] for i in range(m.shape[1])})
    pd.DataFrame(cols).to_csv(out, index=False)
    return out


@pytest.mark.parametrize(("bag", "cols"), [("_2023-10-11-14-35-54.bag", 93), ("_2023-09-07-17-29-41.bag", 64)])
def test_lab_csv_reads_as_the_bag(lab_bags: Path, tmp_path: Path, bag: str, cols: int) -> None:
    a = load(lab_bags / bag)
    b = load(lab_csv(lab_bags / bag, tmp_path / "lab.csv"))
    assert b.metadata.profile == f"lab-{cols}" and b.metadata.format == "csv"
    assert b.metadata.notes == a.metadata.notes
    assert list(a) == list(b)
    for name in a:
        assert a[name].channels == b[name].channels
        np.testing.assert_array_equal(a[name].data, b[name].data, err_msg=name)
        # the same time rule (the logger's own time step), from the recording's start instead of the bag's clock
        np.testing.assert_array_equal(a[name].t_ns - a.t_start_ns, b[name].t_ns - b.t_start_ns, err_msg=name)
        assert b[name].provenance.time_source == "column"


def test_rostopic_echo_names_and_errors(lab_bags: Path, tmp_path: Path) -> None:
    bag = lab_bags / "_2023-10-17-16-54-45.bag"
    a = load(bag)
    b = load(lab_csv(bag, tmp_path / "echo.csv", names="field.data{}", time="%time"))  # rostopic echo -p's own names
    assert b.metadata.profile == "lab-93" and np.array_equal(a["actuators"].data, b["actuators"].data, equal_nan=True)
    df = pd.read_csv(tmp_path / "echo.csv").drop(columns=["field.data92"])  # 92 columns: neither layout
    df.to_csv(tmp_path / "short.csv", index=False)
    with pytest.raises(MappingError, match=r"short\.csv: .*nor the lab's"):
        load(tmp_path / "short.csv")


def test_synthetic_lab_csv_without_shared(tmp_path: Path) -> None:
    n = 40
    m = np.zeros((n, 93))
    m[:, 47] = 0.005  # the control time step, s
    m[:, 34:38] = 10.0
    m[:, 48] = 22.5
    cols: dict[str, object] = {"time": np.arange(n) * 5_000_000, "layout.data_offset": 0}
    cols.update({f"data[{i}]": m[:, i] for i in range(93)})
    pd.DataFrame(cols).to_csv(tmp_path / "s.csv", index=False)
    log = load(tmp_path / "s.csv")
    assert log.metadata.profile == "lab-93"
    np.testing.assert_array_equal(log["actuators"].t_ns, np.arange(n) * 5_000_000)
    assert float(log["battery"]["voltage"][0]) == 22.5 and float(log["actuators"]["thrust_4"][-1]) == 10.0
