"""NMEA 0183 reader: the real walk excerpt against the RTKLIB file, and hand-made logs."""
from __future__ import annotations

import datetime as dt
import functools
import math
from pathlib import Path

import numpy as np
import pytest

from skinav_graph.core.errors import InputFileError
from skinav_graph.io import timesys
from skinav_graph.io.nmea import NmeaOptions, load_nmea, read_nmea
from skinav_graph.io.rtklib import read_rtklib_pos
from helpers.paths import TEST_DATA

DATA = TEST_DATA
GEOID_N = -21.387   # GGA geoid separation at the walk site


def s(body: str) -> str:
    """A sentence with its checksum."""
    return f"${body}*{functools.reduce(lambda a, c: a ^ ord(c), body, 0):02X}"


def gga(t="120000.00", q=1, hdop="0.9", alt="500.000", sep="48.000", talker="GP", lat="4616.2000", lon="00728.8000",
        ns="10"):
    return s(f"{talker}GGA,{t},{lat},N,{lon},E,{q},{ns},{hdop},{alt},M,{sep},M,,")


def rmc(t="120000.00", date="150226", spd="", cog="", status="A", talker="GP"):
    return s(f"{talker}RMC,{t},{status},4616.2000,N,00728.8000,E,{spd},{cog},{date},,,A")


def write(tmp_path: Path, lines, name="log.nmea") -> Path:
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def test_real_excerpt_agrees_with_the_rtklib_file():
    n, rep = load_nmea(DATA / "walk_gnss_excerpt.nmea")
    p = read_rtklib_pos(DATA / "walk_gnss_excerpt.pos")
    assert len(n) == len(p) == 80 and rep.used == 80 and not rep.skipped
    # NMEA stamps are rounded to 10 ms UTC; the .pos file truncated the precise epoch to 1 ms.
    np.testing.assert_allclose(n.t_s, p.t_s, atol=1.5e-3)
    assert n.t_s[0] == pytest.approx(timesys.gpst_unix_from_utc_calendar(2025, 8, 28, 17, 30, 31.75))
    # Positions: GGA keeps 1e-7 minutes, the .pos 1e-7 degrees (≈1.1 cm); heights differ by the geoid only.
    from skinav_graph.nav.earth import LocalFrame
    fr = LocalFrame(float(p.lat_deg[0]), float(p.lon_deg[0]), float(p.height_m[0]))
    d = n.pos_n(fr) - p.pos_n(fr)
    assert np.abs(d[:, :2]).max() < 0.006
    np.testing.assert_allclose(n.height_m, p.height_m + GEOID_N, atol=1.5e-3)
    np.testing.assert_array_equal(n.quality, p.quality)     # GGA 4/5 → RTKLIB 1/2
    # Without GST: σ_N = σ_E = HDOP·UERE/√2 and σ_D = 1.7·HDOP·UERE (no GSA in this log), UERE by quality.
    fix = n.quality == 1
    np.testing.assert_allclose(n.sigma_pos_n[fix][0], [0.62 * 0.02 / math.sqrt(2)] * 2 + [1.7 * 0.62 * 0.02])
    np.testing.assert_allclose(n.sigma_pos_n[~fix][0, 0], 0.62 * 0.3 / math.sqrt(2))
    # Horizontal velocity from RMC speed and course agrees with the receiver's NED velocity; vertical unknown.
    assert n.vel_n is not None and np.isnan(n.vel_n[:, 2]).all() and not n.has_velocity.any()
    moving = np.hypot(p.vel_n[:, 0], p.vel_n[:, 1]) > 0.5
    assert moving.sum() > 40
    np.testing.assert_allclose(n.vel_n[:, :2], p.vel_n[:, :2], atol=0.1)
    np.testing.assert_allclose(n.sigma_vel_n[moving, :2], 0.1)


def test_date_from_option_when_the_log_has_no_rmc(tmp_path):
    lines = [ln for ln in (DATA / "walk_gnss_excerpt.nmea").read_text().splitlines() if "RMC" not in ln]
    p = write(tmp_path, lines)
    with pytest.raises(InputFileError, match="no RMC or ZDA sentence with a date: give date"):
        read_nmea(p)
    n = read_nmea(p, date=dt.date(2025, 8, 28))
    ref = read_nmea(DATA / "walk_gnss_excerpt.nmea")
    np.testing.assert_allclose(n.t_s, ref.t_s)
    assert n.vel_n is None      # speed came from RMC only


def test_gst_sigmas_and_gsa_vdop(tmp_path):
    lines = [rmc("120000.00"), gga("120000.00", q=2, hdop="1.2"),
             s("GPGST,120000.00,1.1,0.8,0.5,30.0,0.45,0.35,0.9"),
             rmc("120001.00"), gga("120001.00", q=2, hdop="1.2"), s("GNGSA,A,3,01,02,03,04,,,,,,,,,2.0,1.2,1.6")]
    n = read_nmea(write(tmp_path, lines))
    np.testing.assert_allclose(n.sigma_pos_n[0], [0.45, 0.35, 0.9])
    np.testing.assert_allclose(n.sigma_pos_n[1], [1.2 * 1.0 / math.sqrt(2)] * 2 + [1.6 * 1.0])   # DGPS UERE 1 m
    assert list(n.quality) == [4, 4]
    custom = read_nmea(write(tmp_path, lines, "b.nmea"), uere_dgps_m=2.0)
    np.testing.assert_allclose(custom.sigma_pos_n[1], [1.2 * 2.0 / math.sqrt(2)] * 2 + [1.6 * 2.0])


def test_quality_mapping_and_skips(tmp_path):
    lines = []
    for k, q in enumerate([1, 2, 4, 5, 3, 0, 6]):
        t = f"1200{k:02d}.00"
        lines += [rmc(t), gga(t, q=q)]
    n, rep = load_nmea(write(tmp_path, lines))
    assert list(n.quality) == [5, 4, 1, 2, 6]
    assert rep.skipped == {"GGA fix quality 0 (invalid)": 1, "GGA fix quality 6 (dead reckoning)": 1}
    assert n.height_m[0] == pytest.approx(548.0)          # altitude + geoid separation
    assert n.lat_deg[0] == pytest.approx(46 + 16.2 / 60) and n.lon_deg[0] == pytest.approx(7 + 28.8 / 60)
    assert (n.num_sats == 10).all()


def test_velocity_from_rmc_and_vtg(tmp_path):
    kn = 10.0 / (1852.0 / 3600.0)         # 10 m/s in knots
    lines = [rmc("120000.00", spd=f"{kn:.4f}", cog="90.0"), gga("120000.00"),
             rmc("120001.00", status="V"), s(f"GPVTG,180.0,T,,M,{kn:.4f},N,36.0,K,A"), gga("120001.00"),
             rmc("120002.00", spd="0.1", cog=""), gga("120002.00"),
             rmc("120003.00", spd="5.0", cog=""), gga("120003.00")]
    n = read_nmea(write(tmp_path, lines))
    np.testing.assert_allclose(n.vel_n[0, :2], [0.0, 10.0], atol=1e-3)
    np.testing.assert_allclose(n.vel_n[1, :2], [-10.0, 0.0], atol=1e-3)
    np.testing.assert_allclose(n.vel_n[2, :2], [0.0, 0.0])             # static: course left empty
    assert n.sigma_vel_n[2, 0] == pytest.approx(math.hypot(0.1, 0.1 * 1852 / 3600))
    assert np.isnan(n.vel_n[3]).all()                                  # 2.6 m/s without course: unknown
    assert np.isnan(n.vel_n[:, 2]).all() and np.isnan(n.sigma_vel_n[:, 2]).all()
    assert read_nmea(write(tmp_path, lines, "b.nmea"), velocity=False).vel_n is None


def test_midnight_rollover_and_leap_second(tmp_path):
    # RMC only in the first epoch: the next epoch after midnight takes the next day.
    lines = [rmc("235959.50", date="280825"), gga("235959.50"), gga("000000.50")]
    n = read_nmea(write(tmp_path, lines, "a.nmea"))
    assert np.diff(n.t_s)[0] == pytest.approx(1.0)
    assert n.t_s[1] == pytest.approx(timesys.gpst_unix_from_utc_calendar(2025, 8, 29, 0, 0, 0.5))
    # A GGA before the first RMC of the next day belongs to the previous day.
    lines = [gga("235959.50"), rmc("000000.50", date="290825"), gga("000000.50")]
    m = read_nmea(write(tmp_path, lines, "b.nmea"))
    np.testing.assert_allclose(m.t_s, n.t_s)
    # The inserted second of 2016-12-31.
    lines = [rmc("235959.50", date="311216"), gga("235959.50"), rmc("235960.50", date="311216"), gga("235960.50"),
             rmc("000000.50", date="010117"), gga("000000.50")]
    leap = read_nmea(write(tmp_path, lines, "c.nmea"))
    np.testing.assert_allclose(np.diff(leap.t_s), [1.0, 1.0])
    assert leap.t_s[2] == pytest.approx(timesys.gpst_unix_from_unix_utc(1483228800.5))


def test_talkers_and_gps_time_option(tmp_path):
    lines = [rmc("120000.00", talker="GN"), gga("120000.00", talker="BD"), rmc("120001.00", talker="GA"),
             gga("120001.00", talker="GL"), s("XXGGA,120002.00,4616.2,N,00728.8,E,1,9,1.0,500.0,M,48.0,M,,"),
             s("PUBX,00,120002.00")]
    n = read_nmea(write(tmp_path, lines))
    assert len(n) == 2
    g = read_nmea(write(tmp_path, lines, "b.nmea"), time_system="gpst")
    np.testing.assert_allclose(n.t_s - g.t_s, 18.0)


def test_missing_geoid_separation(tmp_path):
    p = write(tmp_path, [rmc(), gga(sep="")])
    with pytest.raises(InputFileError, match="geoid separation is empty") as e:
        read_nmea(p)
    assert e.value.line == 2
    assert read_nmea(p, geoid_separation_m=50.0).height_m[0] == pytest.approx(550.0)


def test_checksum_failures_raise_or_are_counted(tmp_path):
    good = [rmc("120000.00"), gga("120000.00"), rmc("120001.00"), gga("120001.00")]
    bad = list(good)
    bad[3] = bad[3].replace("4616.2000", "4616.2001")       # payload changed, checksum kept
    p = write(tmp_path, bad)
    with pytest.raises(InputFileError, match="checksum failed.*strict: false") as e:
        read_nmea(p)
    assert e.value.line == 4 and str(p) in str(e.value)
    n, rep = load_nmea(p, NmeaOptions(strict=False))
    assert len(n) == 1 and rep.skipped == {"checksum failures": 1, "epochs without GGA": 1}
    nocs = write(tmp_path, good[:3] + [good[3].split("*")[0]], "b.nmea")
    with pytest.raises(InputFileError, match="checksum missing") as e:
        read_nmea(nocs)
    assert e.value.line == 4


@pytest.mark.parametrize("lines, match, line", [
    ([rmc(), gga(), "hello world"], "not an NMEA sentence", 3),
    ([rmc(), s("GPGGA")], "malformed NMEA sentence", 2),
    ([rmc(), gga(), gga()], "second GGA for the time .*duplicate timestamp", 3),
    ([rmc("120001.00"), gga("120001.00"), rmc("120000.00"), gga("120000.00")], "earlier than the previous epoch", 3),
    ([rmc(), gga(lat="46x6.2")], "cannot parse lat", 2),
    ([rmc(), gga(alt="abc")], "altitude: cannot parse 'abc'", 2),
    ([rmc(), gga(t="126000.00")], "invalid time of day", 2),
    ([rmc(date="320825"), gga()], "invalid date", 1),
    ([s("GPGSV,1,1,00")], "no GGA/RMC sentences", None),
    ([rmc(), gga(q=0)], "no usable fixes", None),
])
def test_malformed_logs_name_the_line(tmp_path, lines, match, line):
    p = write(tmp_path, lines)
    with pytest.raises(InputFileError, match=match) as e:
        read_nmea(p)
    assert e.value.line == line and str(p) in str(e.value)


def test_non_strict_skips_junk_lines(tmp_path):
    p = write(tmp_path, ["garbage", rmc(), gga(), "\x00\x01binary"])
    n, rep = load_nmea(p, NmeaOptions(strict=False))
    assert len(n) == 1 and rep.skipped == {"non-NMEA lines": 2}


def test_proprietary_and_unknown_sentences_are_skipped_and_counted_in_strict_mode(tmp_path):
    # The real walk log with what Unicore (UM98x: $SNRSTAT, $GYOACC), Quectel ($PQTM...) and u-blox ($PUBX)
    # receivers add, each with a valid checksum, plus a used sentence type from an unknown talker.
    real = (DATA / "walk_gnss_excerpt.nmea").read_text().splitlines()
    extra = [s("SNRSTAT,1,44,45,46,0"), s("GYOACC,-0.013,0.021,9.807,1"), s("PQTMVER,MODULE_L89HANR,2.0"),
             s("PUBX,00,081350.00,4717.113210,N,00833.915187,E,546.589,G3,2.1,2.0,0.007,77.52,0.007,,0.92,1.19,"
               "0.77,9,0,0"), s("XXGGA,173031.75,4005.80,N,10508.82,W,1,05,1.0,1601.0,M,-21.387,M,,"),
           s("GPXYZ,1,2")]
    mixed = []
    for ln in real:
        mixed.append(ln)
        if ln.startswith("$GNGGA"):
            mixed += extra
    p = write(tmp_path, mixed)
    want, rep0 = load_nmea(DATA / "walk_gnss_excerpt.nmea")
    got, rep = load_nmea(p)                                   # strict: true (the default)
    assert got.equals(want, rtol=0, atol=0) and rep.skipped == rep0.skipped
    assert rep.ignored == {f"${a}": 80 for a in ("SNRSTAT", "GYOACC", "PQTMVER", "PUBX", "XXGGA", "GPXYZ")}
    assert "ignored 80 $GPXYZ, 80 $GYOACC" in rep.summary()
    # a proprietary sentence with a bad checksum, or a broken standard one, still stops a strict read
    bad = s("SNRSTAT,1,44,45,46,0")[:-1] + "0"
    with pytest.raises(InputFileError, match=r"line 3: NMEA checksum failed"):
        load_nmea(write(tmp_path, real[:2] + [bad] + real[2:], "bad.nmea"))
    with pytest.raises(InputFileError, match=r"line 3: malformed NMEA sentence"):
        load_nmea(write(tmp_path, real[:2] + [s("GNGGA")] + real[2:], "broken.nmea"))
    assert load_nmea(write(tmp_path, real[:2] + [bad] + real[2:], "bad.nmea"), NmeaOptions(strict=False))[1].skipped \
        == {**rep0.skipped, "checksum failures": 1}
