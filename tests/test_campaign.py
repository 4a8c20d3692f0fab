"""fw-campaign: the campaign file, the drawn airframes, one flight, and a small campaign
on a LocalCluster (same seed, same JSON; a restarted run flies only what is missing; an
existing cluster at --scheduler gives the same flights)."""

from __future__ import annotations

import json
import math

import pytest

from companion.controllers.gains import load_gains
from companion.trajectories import load_trajectory
from fwuav_tools import campaign as cli
from fwuav_tools.campaign_flight import autopilot_gains, fly_flight, identify
from fwuav_tools.campaign_report import best_shares, distribution
from fwuav_tools.campaign_spec import (
    REIDENTIFIED,
    CampaignError,
    campaign_from_dict,
    draw_airframe,
    load_campaign,
)
from fwuav_tools.reproduce import fly
from sim_vehicle.params import AirframeParams

SMALL = """\
[campaign]
controllers = ["pid", "mfac", "mfpc-pd", "mfpc-l1", "mpc"]
trajectories = ["circle"]
draws = 8
seed = 3
duration_s = 22.0
mpc_reidentified = false

[airframe]
mass_kg = { uniform = [0.85, 1.15] }
C_m_alpha = { normal = [1.0, 0.1] }
flap_tau_s = { uniform = [0.5, 2.0] }
flap_amplitude = { choice = [0.0, 0.3], by = "value" }

[autopilot]
course = { uniform = [0.7, 1.3] }
"""


def test_the_example_is_a_valid_campaign_of_five_controllers_on_the_circle(
        tmp_path, capsys) -> None:
    assert cli.main(["--example"]) == 0
    path = tmp_path / "example.toml"
    path.write_text(capsys.readouterr().out)
    c = load_campaign(path)
    assert c.controllers == ("pid", "mfac", "mfpc-pd", "mfpc-l1", "mpc")
    assert c.trajectories == ("circle",)
    assert c.rows[-1] == REIDENTIFIED


@pytest.mark.parametrize(("body", "key"), [
    ("[campaign]\nflights = 3\n", "campaign.flights"),
    ("[campaign]\ncontrollers = ['pid', 'lqr']\n", "campaign.controllers"),
    ("[campaign]\ndraws = 0\n", "campaign.draws"),
    ("[campaign]\nwinds = ['gale']\n", "campaign.winds"),
    ("[airframe]\nwingspan = { uniform = [0.9, 1.1] }\n", "airframe.wingspan"),
    ("[airframe]\nmass_kg = { uniform = [1.1, 0.9] }\n", "airframe.mass_kg.uniform"),
    ("[airframe]\nmass_kg = { gamma = [1.0] }\n", "airframe.mass_kg"),
    ("[airframe]\nmass_kg = { uniform = [0.9, 1.1], by = 'times' }\n", "airframe.mass_kg.by"),
    ("[autopilot]\nyaw = { uniform = [0.9, 1.1] }\n", "autopilot.yaw"),
    ("[autopilot]\ndesigned_on = 'wind tunnel'\n", "autopilot.designed_on"),
    ("[campaign]\nseed = 'one'\n", "campaign.seed"),
    ("[campaign]\nscenarios = ['circle']\nwinds = ['none']\n", "campaign.scenarios"),
    ("[campaign]\nscenarios = ['circle@gale']\n", "campaign.winds"),
    ("[campaign]\nscenarios = ['spiral']\n", "campaign.trajectories"),
    ("not toml [", "invalid TOML"),
])
def test_a_bad_campaign_file_exits_2_naming_the_key(tmp_path, capsys, body, key) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(body)
    assert cli.main([str(path), "--store", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fw-campaign: error: ") and key in err, err
    assert err.count("\n") == 1
    assert not (tmp_path / "s").exists()


def test_bad_flags_exit_2(tmp_path, capsys) -> None:
    path = tmp_path / "c.toml"
    path.write_text(SMALL)
    for argv in (["--duration", "10"], ["--workers", "0"],
                 ["--scheduler", "tcp://127.0.0.1:1", "--workers", "2"],
                 ["--scheduler", "localhost"]):
        assert cli.main([str(path), "--store", str(tmp_path / "s"), *argv]) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("fw-campaign: error: ") and argv[0] in err, err
    assert cli.main([]) == 2


def test_scenarios_are_every_trajectory_in_every_wind_or_a_list() -> None:
    grid = campaign_from_dict({"campaign": {"trajectories": ["circle", "s-curve"],
                                            "winds": ["none", "crosswind"]}}, "g")
    assert len(grid.scenarios) == 4
    listed = campaign_from_dict({"campaign": {"scenarios": [
        "circle", "s-curve", "circle@crosswind"]}}, "l")
    assert listed.scenarios == (("circle", "none"), ("s-curve", "none"),
                                ("circle", "crosswind"))


def test_a_draw_depends_on_the_seed_and_its_index_only() -> None:
    data = {"airframe": {"mass_kg": {"uniform": [0.5, 1.5]}}}
    a = campaign_from_dict({**data, "campaign": {"draws": 3}}, "a")
    b = campaign_from_dict({**data, "campaign": {"draws": 50}}, "b")
    assert draw_airframe(a, 2) == draw_airframe(b, 2)
    assert a.fingerprint() == b.fingerprint()
    other = campaign_from_dict({**data, "campaign": {"seed": 2}}, "a")
    assert draw_airframe(other, 2).params.mass_kg != draw_airframe(a, 2).params.mass_kg
    assert other.fingerprint() != a.fingerprint()
    masses = [draw_airframe(b, i).params.mass_kg for i in range(50)]
    assert 0.5 * 11.0 <= min(masses) < max(masses) <= 1.5 * 11.0


def test_the_nominal_airframe_flies_as_fw_reproduce_flies_it() -> None:
    """No distributions: the campaign's flight is fw-reproduce's (one code path)."""
    c = campaign_from_dict({"campaign": {"duration_s": 25.0}}, "nominal")
    assert draw_airframe(c, 0).params == AirframeParams()
    row = fly_flight(c, 0, "circle", "none", "mfpc-l1")
    ref = fly("mfpc-l1", load_trajectory("circle"), "none", 25.0,
              load_gains(None, controller="mfpc-l1"), seed=row["seed"]).result
    assert row["rmse_m"] == ref.rmse_m and row["rmse_settled_m"] == ref.rmse_settled_m


def test_the_reidentified_mpc_fits_the_drawn_inner_loop() -> None:
    """A slower course loop (half its gains) is seen by the step test [1.41 s against
    0.84 s]; on the nominal airframe the fit is the gains file's [0.67, 0.80] s within
    10 %."""
    c = campaign_from_dict({"autopilot": {"course": {"uniform": [0.5, 0.5]}}}, "slow")
    draw = draw_airframe(c, 0)
    _, tau_c = identify(draw, autopilot_gains(c, draw))
    nominal = campaign_from_dict({}, "nominal")
    d0 = draw_airframe(nominal, 0)
    tau_v0, tau_c0 = identify(d0, autopilot_gains(nominal, d0))
    assert tau_v0 == pytest.approx(0.67, rel=0.1) and tau_c0 == pytest.approx(0.80, rel=0.1)
    assert tau_c > 1.5 * tau_c0


def test_summary_statistics() -> None:
    assert distribution([3.0, 1.0, 2.0, math.inf]) == {
        "median": 2.0, "p90": None, "p99": None, "worst": None}
    flights = [{"draw": d, "trajectory": "circle", "wind": "none", "controller": c,
                "rmse_settled_m": e, "diverged": e is None}
               for d, row in enumerate([(1.0, 2.0, 3.0), (2.0, 1.0, 1.0), (None, None, 5.0)])
               for c, e in zip(("a", "mpc", REIDENTIFIED), row)]
    shares = best_shares(flights, ["a", "mpc", REIDENTIFIED])
    # draw 0: a; draw 1: mpc; draw 2: nobody among (a, mpc); with mpc-reid in mpc's place
    # it wins draws 1 and 2 (on draw 1 it ties... no: 1.0 < a's 2.0) and not draw 0
    assert shares == {"a": 1 / 3, "mpc": 1 / 3, REIDENTIFIED: 2 / 3}


@pytest.mark.cluster
@pytest.mark.timeout(120)
def test_a_small_campaign_on_a_local_cluster_is_reproducible_and_resumes(
        tmp_path, capsys) -> None:
    """8 draws x 5 controllers x circle, 22 s flights, on 2 worker processes."""
    from dask.distributed import LocalCluster

    path = tmp_path / "small.toml"
    path.write_text(SMALL)
    store = tmp_path / "store"
    first, again, other = (tmp_path / n for n in ("a.json", "b.json", "c.json"))
    args = [str(path), "--workers", "2", "--store", str(store)]
    assert cli.main([*args, "--json", str(first), "--plot", str(tmp_path / "plots")]) == 0
    err = capsys.readouterr().err
    assert "flew 40 flights (0 from the store)" in err, err
    assert (tmp_path / "plots" / "campaign_ecdf.png").stat().st_size > 10000
    doc = json.loads(first.read_text())
    assert len(doc["flights"]) == 40
    assert set(doc["summary"]) == {"pid", "mfac", "mfpc-pd", "mfpc-l1", "mpc"}
    for s in doc["summary"].values():
        assert set(s["rmse_settled_m"]) == {"median", "p90", "p99", "worst"}
        assert 0.0 <= s["divergence_rate"] <= 1.0
    assert sum(s["best_share"] for s in doc["summary"].values()) == pytest.approx(1.0)
    f = doc["flights"][0]
    assert {"draw", "parameters", "controller", "trajectory", "rmse_m", "rmse_settled_m",
            "diverged"} <= set(f) and "mass_kg" in f["parameters"]

    # interrupted: some flights never reached the store; the rerun flies only those
    stored = sorted((p for p in store.rglob("d*.json")), key=lambda p: p.name)
    assert len(stored) == 40
    for p in stored[::10]:
        p.unlink()
    assert cli.main([*args, "--json", str(again)]) == 0
    assert "flew 4 flights (36 from the store)" in capsys.readouterr().err
    assert again.read_bytes() == first.read_bytes()
    assert cli.main([*args, "--json", str(again)]) == 0
    assert "all 40 flights from the store" in capsys.readouterr().err

    # a fresh store on an existing cluster: the same flights
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp://",
                      dashboard_address=None) as cluster:
        assert cli.main([str(path), "--draws", "1", "--store", str(tmp_path / "fresh"),
                         "--scheduler", cluster.scheduler_address, "--json",
                         str(other)]) == 0
    assert "flew 5 flights" in capsys.readouterr().err
    assert json.loads(other.read_text())["flights"] == doc["flights"][:5]


def test_a_campaign_without_a_file_or_with_a_missing_one_is_refused(tmp_path, capsys) -> None:
    with pytest.raises(CampaignError, match="No such file"):
        load_campaign(tmp_path / "missing.toml")
