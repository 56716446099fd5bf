"""One CSV format for every recording: ``run --record``, ``hydrotrack record`` and the experiments."""

from __future__ import annotations

import io

import numpy as np

from daemon.net.cli import write_csv as record_csv
from daemon.net.telemetry_codec import decode_batch, encode_batch
from daemon.recording.reader import load_csv
from daemon.recording.tables import write_axis_csv
from daemon.runtime.recorder import CsvWriter
from daemon.runtime.telemetry import AXIS_FIELDS, AXIS_PIN


def test_integers_time_and_values_each_in_their_format():
    f = io.StringIO()
    w = CsvWriter(f, ["tick", "t_s", "x.position_m", "x.state", "skipped_ticks"])
    w.write(np.array([[7, 1e6 + 0.001, 0.299975, 2, 0], [8, 1e6 + 0.002, np.nan, np.nan, 1]]))
    lines = f.getvalue().splitlines()
    assert lines[0] == "tick,t_s,x.position_m,x.state,skipped_ticks"
    assert lines[1] == "7,1000000.001000000,0.299975,2,0"
    assert lines[2] == "8,1000000.002000000,nan,,1"  # a value missing: nan; an integer missing: empty


def test_the_three_writers_write_the_same_format(tmp_path):
    # the experiments' record
    t = np.arange(3) * 1e-3
    p1 = write_axis_csv(tmp_path / "exp.csv", "x", {"t": "s", "x": "m"}, {"t": t, "x": np.array([0.1, 0.2, 0.3])})
    # hydrotrack record: Zenoh batches of one axis, a day into the loop's time (t_s to the microsecond)
    nf = len(AXIS_FIELDS)
    vals = np.zeros((2, nf))
    vals[:, AXIS_PIN["position_m"]] = (0.15, 0.150025)
    vals[:, AXIS_PIN["state"]] = 2
    ticks = np.array([86_400_000, 86_400_001])
    b = decode_batch(encode_batch(0, 1, 1, 0, 0, ticks, ticks * 1e-3, vals))
    p2 = tmp_path / "rec.csv"
    assert record_csv(p2, ["x"], {"x": [b]}) == 2
    for p in (p1, p2):
        head, first = p.read_text().splitlines()[:2]
        cells = dict(zip(head.split(","), first.split(","), strict=True))
        assert "." not in cells["tick"] and len(cells["t_s"].split(".")[1]) == 9, (p.name, cells)
    d = load_csv(p2).axes["x"]
    np.testing.assert_allclose(d["t_s"], ticks * 1e-3, rtol=0, atol=1e-9)  # a day in, to the nanosecond
    assert list(d["state"]) == [2.0, 2.0] and np.float32(d["position_m"][1]) == np.float32(0.150025)  # exact
