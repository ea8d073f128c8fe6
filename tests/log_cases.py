"""Small wheel logs written for the log tests (CSV plus a TOML sidecar)."""

from __future__ import annotations

import numpy as np

from fitting import WheelLog

HEADER = "slip,slip_angle_deg,load_n,drawbar_pull_n"
SIDECAR = "radius_m = 0.1\nwidth_m = 0.05\n"


def write_log(tmp_path, text, name="log.csv", sidecar=SIDECAR):
    path = tmp_path / name
    path.write_text(text)
    if sidecar is not None:
        path.with_suffix(".toml").write_text(sidecar)
    return path


def assert_arrays_equal(a: WheelLog, b: WheelLog):
    for field in WheelLog._fields[:-1]:
        x, y = np.asarray(getattr(a, field)), np.asarray(getattr(b, field))
        assert x.dtype == y.dtype, field
        np.testing.assert_array_equal(x, y, err_msg=field)
