"""GPX reading (gpxpy): a hand-made phone-app file reads back exactly; bad files name the file and the point."""
from __future__ import annotations

import datetime as dt

import numpy as np
import pytest

from skinav_graph.core.errors import InputFileError
from skinav_graph.io.gpx import GpxOptions, read_gpx

from helpers.gpx_files import HEAD, pt, trk


def test_skiapp_style_file_reads_back_exactly(tmp_path):
    p = tmp_path / "day.gpx"
    p.write_text(HEAD + trk("a", "Hold", [pt(45.9, -74.27, "2022-12-24T14:45:39Z", 273.75, 7.5, 0.16, 228),
                                          pt(45.9001, -74.27, "2022-12-24T14:45:40Z", 273.5, 6.0, 2.0, 90)])
                 + trk("b", "Downhill", [pt(45.9001, -74.27, "2022-12-24T14:45:40Z", 273.5, 6.0, 2.0, 90),   # repeated
                                         pt(45.9002, -74.2701, "2022-12-24T14:45:41Z", 271.0, 5.0, 8.0, 180)])
                 + "</gpx>\n")
    r = read_gpx(p, GpxOptions(geoid_separation_m=-32.0))
    t0 = dt.datetime(2022, 12, 24, 14, 45, 39, tzinfo=dt.timezone.utc).timestamp() + 18.0     # GPS − UTC = 18 s
    np.testing.assert_array_equal(r.fixes.t_s, t0 + np.array([0.0, 1.0, 2.0]))
    np.testing.assert_array_equal(r.fixes.lat_deg, [45.9, 45.9001, 45.9002])
    np.testing.assert_array_equal(r.fixes.height_m, np.array([273.75, 273.5, 271.0]) - 32.0)
    np.testing.assert_array_equal(r.speed_mps, [0.16, 2.0, 8.0])
    np.testing.assert_allclose(r.fixes.vel_n[:, :2], [[0.16 * np.cos(np.radians(228)), 0.16 * np.sin(np.radians(228))],
                                                      [0.0, 2.0], [-8.0, 0.0]], atol=1e-12)
    assert np.isnan(r.fixes.vel_n[:, 2]).all()
    np.testing.assert_allclose(r.fixes.sigma_pos_n[:, 0], np.array([7.5, 6.0, 5.0]) * 3.0 / np.sqrt(2))
    assert [(x.name, x.type, x.i0, x.i1) for x in r.tracks] == [("a", "Hold", 0, 2), ("b", "Downhill", 2, 3)]
    assert r.report.skipped == {"repeated points": 1}


def test_ele_wins_over_geoidheight_in_auto_mode_and_missing_speed_is_none(tmp_path):
    p = tmp_path / "x.gpx"
    p.write_text(HEAD + trk("a", "", [pt(45.0, 7.0, "2022-01-01T10:00:00Z", 100.0, ele=True),
                                      pt(45.0, 7.0001, "2022-01-01T10:00:01Z", 101.0, ele=True)]) + "</gpx>")
    r = read_gpx(p)
    np.testing.assert_array_equal(r.fixes.height_m, [100.0, 101.0])
    assert r.speed_mps is None and r.fixes.vel_n is None


@pytest.mark.parametrize("body, fragment", [
    (trk("a", "", [pt(45, 7, "2022-01-01T10:00:01Z", 1), pt(45, 7.1, "2022-01-01T10:00:00Z", 1)]),
     "track 1, point 2: time 2022-01-01T10:00:00Z is not after"),
    (trk("a", "", ['<trkpt lat="45" lon="7"><ele>1</ele></trkpt>']), "track 1 (a), point 1: no <time>"),
    (trk("a", "", [pt(45, 7, "2022-01-01T10:00:00Z", 1, speed="fast")]), "cannot read speed 'fast'"),
    ("<trk><trkseg><trkpt lat='45'", "not a readable GPX file"),
    ("", "no track points"),
])
def test_bad_gpx_files_name_the_file_and_the_point(tmp_path, body, fragment):
    p = tmp_path / "bad.gpx"
    p.write_text(HEAD + body + ("</gpx>" if body.endswith("\n") or not body else ""))
    with pytest.raises(InputFileError, match="bad.gpx") as err:
        read_gpx(p)
    assert fragment in str(err.value)
