"""The benchmark peers (fwuav_tools/peers) and the peers table's arithmetic, no flight:
the floor client's hand-packed frames are byte for byte what pymavlink packs, its frame
cutter reads what pymavlink sends, and the ratios and goals come out of the figures."""

from __future__ import annotations

import struct

import pytest

from fwuav_tools import bench, bench_peers
from fwuav_tools.peers import floor, stream_intervals_us, trivial_attitude
from mavlink_bridge.core import ids


def test_floor_packs_set_attitude_target_as_pymavlink():
    mav = ids.dialect.MAVLink(None, 1, 191)
    q = [0.9987502, 0.0499792, 0.0, 0.0]
    for seq in (0, 7, 255):
        mav.seq = seq
        ours = floor.frame(82, floor._SAT.pack(123456, *q, 0.0, 0.0, 0.0, 0.55, 1, 1, 7), seq)
        theirs = ids.dialect.MAVLink_set_attitude_target_message(
            123456, 1, 1, 7, q, 0.0, 0.0, 0.0, 0.55)
        decoded = mav.decode(bytearray(ours))  # checksum and CRC_EXTRA checked
        assert decoded.get_type() == "SET_ATTITUDE_TARGET"
        assert decoded.q == pytest.approx(q) and decoded.thrust == pytest.approx(0.55)
        assert decoded.type_mask == 7 and decoded.time_boot_ms == 123456
        # pymavlink trims the payload's trailing zeros; ours keeps them: same fields
        assert mav.decode(bytearray(theirs.pack(mav))).q == pytest.approx(decoded.q)


def test_floor_command_long_is_a_valid_set_message_interval():
    mav = ids.dialect.MAVLink(None, 1, 191)
    payload = floor._CMD.pack(32.0, 10000.0, 0, 0, 0, 0, 0, 511, 1, 1, 0)
    msg = mav.decode(bytearray(floor.frame(76, payload, 3)))
    assert msg.command == ids.MAV_CMD_SET_MESSAGE_INTERVAL
    assert (msg.param1, msg.param2, msg.target_system) == (32.0, 10000.0, 1)


def test_stream_intervals_follow_the_rate_and_stop_the_rest():
    rows = dict(stream_intervals_us(50.0))
    assert rows[32] == rows[74] == 20000.0  # LOCAL_POSITION_NED, VFR_HUD at the rate
    assert all(v == -1.0 for k, v in rows.items() if k not in (32, 74))
    assert len(rows) == 9


def test_trivial_law_reads_the_sample():
    assert trivial_attitude(10.0, 10.0, 0.0) == (0.1, 0.5)
    assert trivial_attitude(10.0, -10.0, 4.0) == (-0.1, pytest.approx(0.7))
    assert trivial_attitude(0.0, 0.0, 100.0)[1] == 1.0


def test_ratios_and_goals_from_the_figures():
    cpu = {"floor": 100.0, "pymavlink": 200.0, "companion_zenoh_off": 190.0,
           "companion_zenoh_on": 250.0}
    r = bench_peers._ratios(cpu)
    assert r["off/pymavlink"] == 0.95 and r["off/floor"] == 1.9
    assert r["on/off"] == 1.32 and r["off/mavsdk"] is None
    assert bench_peers._spread([3.0, 1.0, 2.0]) == {"median": 2.0, "min": 1.0, "max": 3.0}


def test_peers_section_is_wired_and_opt_in(monkeypatch):
    sections = bench._sections()
    assert "peers" in sections
    ran: list[str] = []
    def fake_section(name: str):  # controllers returns its two top-level tables itself
        def run(_repeats: int) -> dict[str, object]:
            ran.append(name)
            return {"controllers": {"x": 1}} if name == "controllers" else {"x": 1}
        return run

    fake = {n: fake_section(n) for n in sections}
    monkeypatch.setattr(bench, "_sections", lambda: fake)
    assert bench.main(["--repeats", "1"]) == 0
    assert "peers" not in ran and "sim" in ran


def test_bench_modules_import_without_a_cycle():
    """bench_companion's RK4 anchor comes from bench_steps, not from bench."""
    import ast
    import inspect

    from fwuav_tools import bench_companion
    tree = ast.parse(inspect.getsource(bench_companion))
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert "fwuav_tools.bench" not in imported and "fwuav_tools.bench_steps" in imported


def test_floor_cuts_frames_from_a_datagram():
    """The frame cutter's header reads: msg id 32 at bytes 7..9, the length at byte 1."""
    mav = ids.dialect.MAVLink(None, 1, 1)
    lpn = ids.dialect.MAVLink_local_position_ned_message(5000, 1.0, 2.0, -120.0, 20.0, 3.0, 0.5)
    frame = lpn.pack(mav)
    assert frame[0] == 0xFD and frame[7] == 32 and frame[8] == frame[9] == 0
    body = bytes(frame[10:10 + frame[1]]).ljust(floor._LPN.size, b"\0")
    assert floor._LPN.unpack(body[:floor._LPN.size])[0] == 5000
    assert struct.unpack("<f", body[20:24])[0] == pytest.approx(3.0)


def test_cold_step_measurement_times_every_kind_of_gap():
    from tools import bench_cold

    pairs = bench_cold.recorded("mfpc-l1", 26)
    assert len(pairs) == 26 and pairs[1][0].time_s > pairs[0][0].time_s
    rows = bench_cold.one_round("mfpc-l1", pairs)
    assert set(rows) == set(bench_cold.GAPS)
    for row in rows.values():
        assert 0.0 < row["cpu"] <= row["cpu_p99"], rows
        assert row["wall"] > 0.0, rows
    # the first step models the start (updates == 0), the grid's next sample is 0.35 s
    # on: in 25 steps of 10 ms the model is built on none of the others
    assert not any("model" in row for row in rows.values()), rows
    only = bench_cold.one_round("mfpc-l1", bench_cold.recorded("mfpc-l1", 80), ["none"])
    assert set(only) == {"none"} and only["none"]["model"] > 0.0, only


def test_session_step_measurement_flies_every_sample_through_the_session():
    from tools import bench_session_step

    for fly in (bench_session_step.one_round, bench_session_step.floor_round):
        cpu = fly(60)
        assert set(cpu) == set(bench_session_step.GAPS_S)
        assert [len(v) for v in cpu.values()] == [20, 20]  # 60 samples, 20 warm up
        assert all(us > 0.0 for v in cpu.values() for us in v), cpu


def test_law_ab_steps_a_private_copy_of_another_checkouts_law(tmp_path):
    from pathlib import Path

    from companion.controllers.gains import load_gains
    from companion.controllers.mfpc_l1 import MfpcL1Controller
    from tools import bench_cold, bench_law_ab

    root = Path(__file__).resolve().parents[1]
    other = bench_law_ab.load_other(root)  # this tree's own files, loaded privately
    assert other is not MfpcL1Controller and other.__module__.startswith(bench_law_ab.PRIVATE)
    pairs = bench_cold.recorded("mfpc-l1", 80)
    gains = load_gains(controller="mfpc-l1")
    a, b = MfpcL1Controller(gains), other(gains)
    a.reset(*pairs[0])
    b.reset(*pairs[0])
    for state, ref in pairs[1:]:  # the same code: the same commands, bit for bit
        assert a.step(state, ref) == b.step(state, ref)
    rows = bench_law_ab.one_round({"this": MfpcL1Controller, "other": other}, pairs, 0.0)
    assert set(rows) == {"this", "other"}
    assert all(0.0 < r["median"] <= r["p99"] and r["model"] > 0.0 for r in rows.values())
    with pytest.raises(SystemExit, match="no companion/controllers"):
        bench_law_ab.load_other(tmp_path)
