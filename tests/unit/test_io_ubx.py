"""UBX NAV-PVT reader: the real walk excerpt against its own NMEA and the RTKLIB file; edited messages."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from skinav_graph.nav.earth import LocalFrame
from skinav_graph.core.errors import InputFileError
from skinav_graph.io import timesys
from skinav_graph.io.nmea import read_nmea
from skinav_graph.io.rtklib import read_rtklib_pos
from skinav_graph.io.ubx import UbxOptions, load_ubx, read_ubx
from helpers.paths import TEST_DATA

DATA = TEST_DATA
UBX = DATA / "walk_gnss_excerpt.ubx"
PVT_HDR = b"\xb5\x62\x01\x07"

# NAV-PVT payload offsets and struct formats (u-blox interface description).
FIELDS = {"iTOW": (0, "<I"), "year": (4, "<H"), "month": (6, "B"), "day": (7, "B"), "hour": (8, "B"),
          "min": (9, "B"), "sec": (10, "B"), "valid": (11, "B"), "nano": (16, "<i"), "fixType": (20, "B"),
          "flags": (21, "B"), "hAcc": (40, "<I"), "flags3": (78, "<H")}


def pvt_offsets(data: bytes) -> list[int]:
    out, i = [], data.find(PVT_HDR)
    while i >= 0:
        out.append(i)
        i = data.find(PVT_HDR, i + 1)
    return out


def edit(msg: bytes, **values) -> bytes:
    """A NAV-PVT message with some payload fields replaced and a valid checksum."""
    b = bytearray(msg)
    for k, v in values.items():
        off, fmt = FIELDS[k]
        struct.pack_into(fmt, b, 6 + off, v)
    ca = cb = 0
    for byte in b[2:-2]:
        ca = (ca + byte) & 0xFF
        cb = (cb + ca) & 0xFF
    b[-2], b[-1] = ca, cb
    return bytes(b)


def first_pvt() -> bytes:
    data = UBX.read_bytes()
    i = data.index(PVT_HDR)
    return data[i:i + 100]


def test_real_excerpt_agrees_with_its_nmea_and_the_pos_file():
    u, rep = load_ubx(UBX)
    assert len(u) == 80 and rep.records == 80 and not rep.skipped
    n = read_nmea(DATA / "walk_gnss_excerpt.nmea")   # the GNGGA/GNRMC sentences of the same log
    p = read_rtklib_pos(DATA / "walk_gnss_excerpt.pos")
    # Precise epoch (UTC + nano) vs the 10-ms NMEA stamps and the ms-truncated .pos stamps.
    np.testing.assert_allclose(u.t_s, n.t_s, atol=1e-3)
    np.testing.assert_allclose(u.t_s, p.t_s, atol=1e-3)
    assert u.t_s[0] == pytest.approx(timesys.gpst_unix_from_utc_calendar(2025, 8, 28, 17, 30, 31.749545), abs=1e-6)
    fr = LocalFrame(float(u.lat_deg[0]), float(u.lon_deg[0]), float(u.height_m[0]))
    dn = u.pos_n(fr) - n.pos_n(fr)
    # NAV-PVT lat/lon are integers of 1e-7 deg (±5.6 mm north, ±4.3 mm east at 40°); heights are in mm.
    assert np.abs(dn[:, 0]).max() < 0.0057 and np.abs(dn[:, 1]).max() < 0.0044
    assert np.abs(dn[:, 2]).max() < 1.5e-3
    # The .pos file holds the same solution, but its heights are the hMSL ones (21.387 m above the ellipsoid here).
    dp = u.pos_n(fr) - p.pos_n(fr)
    assert np.abs(dp[:, :2]).max() < 1e-3
    np.testing.assert_allclose(dp[:, 2], 21.387, atol=1.5e-3)
    np.testing.assert_array_equal(u.quality, p.quality)
    # σ_N = σ_E = hAcc/√2, σ_D = vAcc (hAcc 14 mm, vAcc 10 mm in the first message); velocity σ = sAcc/√2.
    np.testing.assert_allclose(u.sigma_pos_n[0], [0.014 / math.sqrt(2)] * 2 + [0.010])
    np.testing.assert_allclose(u.sigma_pos_n, p.sigma_pos_n, atol=1e-6)
    np.testing.assert_allclose(u.vel_n, p.vel_n, atol=1e-9)
    np.testing.assert_allclose(u.sigma_vel_n, p.sigma_vel_n, atol=1e-6)
    assert u.num_sats[0] == 25 and u.has_velocity.all()
    assert read_ubx(UBX, velocity=False).vel_n is None


def test_corrupted_message_raises_with_its_byte_offset(tmp_path):
    data = bytearray(UBX.read_bytes())
    off = pvt_offsets(bytes(data))[2]
    data[off + 6 + 30] ^= 0x5A                      # a latitude byte of message #3
    p = tmp_path / "bad.ubx"
    p.write_bytes(bytes(data))
    with pytest.raises(InputFileError, match=rf"NAV-PVT message #3 at byte offset {off}: checksum mismatch") as e:
        read_ubx(p)
    assert str(p) in str(e.value)
    u, rep = load_ubx(p, UbxOptions(strict=False))
    assert len(u) == 79 and rep.skipped == {"NAV-PVT with a bad checksum": 1}


def test_invalid_epochs_are_skipped_and_counted(tmp_path):
    data = UBX.read_bytes()
    offs = pvt_offsets(data)
    msgs = [data[o:o + 100] for o in offs]
    msgs[1] = edit(msgs[1], fixType=0, flags=0)                  # no fix
    msgs[2] = edit(msgs[2], fixType=2)                           # 2-D fix
    msgs[3] = edit(msgs[3], valid=0)                             # no valid UTC date/time
    msgs[4] = edit(msgs[4], flags3=1)                            # invalidLlh
    msgs[5] = edit(msgs[5], hAcc=0)
    p = tmp_path / "flags.ubx"
    p.write_bytes(b"".join(msgs))
    u, rep = load_ubx(p)
    assert len(u) == 75
    assert rep.skipped == {"epochs without a 3-D fix (fixType 0, gnssFixOk 0)": 1,
                           "epochs without a 3-D fix (fixType 2, gnssFixOk 1)": 1,
                           "epochs without a valid UTC date/time": 1, "epochs flagged invalidLlh": 1,
                           "epochs with a zero accuracy estimate": 1}


def test_week_rollover_from_itow_and_utc_date(tmp_path):
    base = first_pvt()
    # Saturday 2025-08-30 23:59:41.75 UTC = 23:59:59.75 GPST = week 2381, TOW 604799.75; then TOW 0 of week 2382.
    a = edit(base, iTOW=604799750, year=2025, month=8, day=30, hour=23, min=59, sec=41, nano=750000000, valid=0x07)
    b = edit(base, iTOW=0, year=2025, month=8, day=30, hour=23, min=59, sec=42, nano=0, valid=0x07)
    # Not fully resolved (valid bit 2 clear): the iTOW path, with the week from the (approximate) UTC date.
    c = edit(base, iTOW=250, year=2025, month=8, day=30, hour=23, min=59, sec=42, nano=250000000, valid=0x03)
    p = tmp_path / "rollover.ubx"
    p.write_bytes(a + b + c)
    u = read_ubx(p)
    np.testing.assert_allclose(u.t_s, timesys.gpst_unix_from_week_tow([2381, 2382, 2382], [604799.75, 0.0, 0.25]),
                               atol=1e-6)


def test_stale_leap_second_table_is_detected(tmp_path):
    base = first_pvt()
    m = edit(base, sec=30)           # UTC one second early for the same iTOW, as after an unknown leap second
    p = tmp_path / "leap.ubx"
    p.write_bytes(m)
    with pytest.raises(InputFileError, match="leap-second table .* may be out of date"):
        read_ubx(p)


def test_duplicate_epoch_and_stray_bytes(tmp_path):
    data = UBX.read_bytes()
    o = pvt_offsets(data)[0]
    dup = tmp_path / "dup.ubx"
    dup.write_bytes(data[o:o + 100] * 2)
    with pytest.raises(InputFileError, match="#2 .*duplicate or out-of-order epoch"):
        read_ubx(dup)
    # A log that starts in the middle of a message (and carries some garbage) still reads.
    stray = tmp_path / "stray.ubx"
    stray.write_bytes(data[o + 40:o + 100] + b"\xb5\x00junk$X" + data)
    assert len(read_ubx(stray)) == 80


def test_not_a_ubx_log(tmp_path):
    txt = tmp_path / "x.ubx"
    txt.write_text("$GPGGA,hello\n")
    with pytest.raises(InputFileError, match="no UBX NAV-PVT message found"):
        read_ubx(txt)
    (tmp_path / "e.ubx").write_bytes(b"")
    with pytest.raises(InputFileError, match="file is empty"):
        read_ubx(tmp_path / "e.ubx")
    with pytest.raises(InputFileError, match="file not found"):
        read_ubx(tmp_path / "missing.ubx")


# ---- M8-class logs: NAV-SOL with NAV-POSECEF / NAV-VELECEF, no NAV-PVT -----------------------------------------
M8 = DATA / "gnss_receivers" / "ublox_m8_nav_sol.ubx"   # the walk excerpt re-encoded by pyubx2 (see its script)


def m8_messages(path=M8) -> list:
    from pyubx2 import UBX_PROTOCOL, UBXReader
    with open(path, "rb") as f:
        return [m for _, m in UBXReader(f, protfilter=UBX_PROTOCOL) if m is not None]


def encoded(msg, **changes) -> bytes:
    """``msg`` encoded again by pyubx2 with some fields changed (a real encoder: payload layout and checksum)."""
    from pyubx2 import GET, UBXMessage
    fields = {k: v for k, v in vars(msg).items() if not k.startswith("_") and not k.startswith("reserved")}
    return UBXMessage("NAV", msg.identity, GET, **{**fields, **changes}).serialize()


def test_m8_nav_sol_log_reads_like_the_nav_pvt_log_it_was_made_from():
    pvt, _ = load_ubx(UBX)
    sol, rep = load_ubx(M8)
    assert len(sol) == 80 and rep.records == 80 and not rep.skipped and not rep.ignored   # its NMEA text stepped over
    np.testing.assert_allclose(sol.t_s, pvt.t_s, atol=1e-6)        # week + iTOW + fTOW (ns) = the precise epoch
    fr = LocalFrame(float(pvt.lat_deg[0]), float(pvt.lon_deg[0]), float(pvt.height_m[0]))
    d = sol.pos_n(fr) - pvt.pos_n(fr)
    # ECEF in whole cm (≤ 0.87 cm 3-D rounding) against NAV-PVT's 1e-7 deg (≤ 0.56 cm) and mm
    assert np.linalg.norm(d, axis=1).max() < 0.0087 + 0.0057
    assert np.abs(np.linalg.norm(d, axis=1)).mean() < 0.006
    assert np.abs(sol.vel_n - pvt.vel_n).max() < 0.0087 + 0.0005   # cm/s ECEF against mm/s NED
    # σ from pAcc (cm) = √(hAcc² + vAcc²): σ_D = 1.7 σ_N, σ_N = σ_E, σ_N² + σ_E² + σ_D² = pAcc²
    h_acc_mm = pvt.sigma_pos_n[:, 0] * math.sqrt(2) * 1e3
    p_acc_m = np.round(np.hypot(h_acc_mm, pvt.sigma_pos_n[:, 2] * 1e3) / 10) / 100
    np.testing.assert_allclose(np.linalg.norm(sol.sigma_pos_n, axis=1), p_acc_m, rtol=1e-12)
    np.testing.assert_allclose(sol.sigma_pos_n[:, 2], 1.7 * sol.sigma_pos_n[:, 0], rtol=1e-12)
    assert (sol.sigma_pos_n[:, 0] == sol.sigma_pos_n[:, 1]).all()
    # σ of the velocity: sAcc/√2 per axis, sAcc in whole cm/s
    s_acc_m = np.round(pvt.sigma_vel_n[:, 0] * math.sqrt(2) * 100) / 100
    np.testing.assert_allclose(sol.sigma_vel_n, np.repeat(s_acc_m[:, None], 3, 1) / math.sqrt(2), rtol=1e-12)
    assert set(sol.quality.tolist()) == {4}          # diffSoln: NAV-SOL has no carrier solution (RTK) flag
    np.testing.assert_array_equal(sol.num_sats, pvt.num_sats)


def test_nav_sol_alone_and_posecef_velecef_preferred(tmp_path):
    msgs = m8_messages()
    only_sol = tmp_path / "sol.ubx"
    only_sol.write_bytes(b"".join(m.serialize() for m in msgs if m.identity == "NAV-SOL"))
    a, _ = load_ubx(M8)
    b, _ = load_ubx(only_sol)
    np.testing.assert_array_equal(b.t_s, a.t_s)
    np.testing.assert_allclose(b.pos_n(LocalFrame(40.0967, -105.147, 1580.0)),
                               a.pos_n(LocalFrame(40.0967, -105.147, 1580.0)), atol=1e-9)
    # NAV-POSECEF / NAV-VELECEF of the same iTOW win over NAV-SOL's own copy
    out = []
    for m in msgs:
        if m.identity == "NAV-POSECEF" and m.iTOW == msgs[0].iTOW:
            out.append(encoded(m, ecefZ=m.ecefZ + 100, pAcc=50))           # 1 m up-ish, 50 cm accuracy
        elif m.identity == "NAV-VELECEF" and m.iTOW == msgs[0].iTOW:
            out.append(encoded(m, ecefVX=m.ecefVX + 30, sAcc=0))           # sAcc 0: no velocity
        else:
            out.append(m.serialize())
    p = tmp_path / "edited.ubx"
    p.write_bytes(b"".join(out))
    c, _ = load_ubx(p)
    fr = LocalFrame(float(a.lat_deg[0]), float(a.lon_deg[0]), float(a.height_m[0]))
    dz = c.pos_n(fr)[0] - a.pos_n(fr)[0]
    assert np.linalg.norm(dz) == pytest.approx(1.0, abs=1e-6)
    assert np.linalg.norm(c.sigma_pos_n[0]) == pytest.approx(0.50)
    assert not c.has_velocity[0] and c.has_velocity[1:].all()
    np.testing.assert_array_equal(c.pos_n(fr)[1:], a.pos_n(fr)[1:])


def test_nav_sol_invalid_epochs_and_orphans_are_skipped_and_counted(tmp_path):
    msgs = m8_messages()
    sols = [m for m in msgs if m.identity == "NAV-SOL"]
    edits = {("NAV-SOL", sols[1].iTOW): dict(gpsFix=2), ("NAV-SOL", sols[2].iTOW): dict(gpsfixOK=0),
             ("NAV-SOL", sols[3].iTOW): dict(wknSet=0),
             ("NAV-POSECEF", sols[4].iTOW): dict(pAcc=0)}          # the accuracy of the position used
    out = [encoded(m, **edits[(m.identity, m.iTOW)]) if (m.identity, m.iTOW) in edits else m.serialize()
           for m in msgs if not (m.identity == "NAV-SOL" and m.iTOW == sols[5].iTOW)]   # epoch 6: no NAV-SOL
    p = tmp_path / "flags.ubx"
    p.write_bytes(b"".join(out))
    u, rep = load_ubx(p)
    assert len(u) == 75 and rep.records == 79
    assert rep.skipped == {"epochs without a 3-D fix (gpsFix 2, gpsfixOK 1)": 1,
                           "epochs without a 3-D fix (gpsFix 3, gpsfixOK 0)": 1,
                           "epochs without a valid GPS week/time (wknSet, towSet)": 1,
                           "epochs with a zero accuracy estimate": 1,
                           "NAV-POSECEF/VELECEF epochs without NAV-SOL (no fix type, no GPS week)": 1}
    # a corrupted NAV-SOL names its byte offset
    data = bytearray(M8.read_bytes())
    data[6 + 20] ^= 0x11                                              # an ecefX byte of the first NAV-SOL
    bad = tmp_path / "bad.ubx"
    bad.write_bytes(bytes(data))
    with pytest.raises(InputFileError, match=r"NAV-SOL message #1 at byte offset 0: checksum mismatch"):
        load_ubx(bad)
    v, rep = load_ubx(bad, UbxOptions(strict=False))
    assert len(v) == 79 and rep.skipped == {"NAV-SOL with a bad checksum": 1,
                                            "NAV-POSECEF/VELECEF epochs without NAV-SOL (no fix type, no GPS week)": 1}


def test_nav_pvt_wins_over_nav_sol_and_posecef_alone_is_refused(tmp_path):
    both = tmp_path / "both.ubx"
    both.write_bytes(UBX.read_bytes() + M8.read_bytes())
    u, rep = load_ubx(both)
    assert len(u) == 80 and set(u.quality.tolist()) == {1, 2}          # the NAV-PVT epochs (RTK fixed / float)
    assert rep.ignored == {"NAV-POSECEF": 80, "NAV-SOL": 80, "NAV-VELECEF": 80}
    pos = tmp_path / "posecef.ubx"
    pos.write_bytes(b"".join(m.serialize() for m in m8_messages() if m.identity == "NAV-POSECEF"))
    with pytest.raises(InputFileError, match="nor NAV-SOL: NAV-POSECEF carry no fix type and no GPS week"):
        load_ubx(pos)
