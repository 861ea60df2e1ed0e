"""Monte Carlo campaigns: the campaign file, the dispersed values, the flight a worker flies,
the results store and the report (docs/campaigns.md, "How the values are drawn" and "Bad
input" and "What a campaign leaves behind"). The Dask clusters themselves, local and remote,
are in ``test_campaign_cluster.py``."""

from __future__ import annotations

import math
import textwrap

import pyarrow.parquet as pq
import pytest

from bridge.tools import inprocess, summary
from bridge.tools.campaign import report, spec, store
from bridge.tools.campaign.flight import Plan, fly_flight, fly_log, same_row
from bridge.tools.campaign.run import _fingerprint, _scenario_files
from bridge.wire import scenario as scn

MACHINE_FIELDS = ("wall_time_s", "realtime_factor")  # the machine's speed, not the flight's


def _without(d: dict, keys=MACHINE_FIELDS) -> dict:
    return {k: v for k, v in d.items() if k not in keys}


def test_a_flight_kept_in_memory_summarises_as_its_log_does(tmp_path):
    sc = scn.load("vanguard", ["timing.max_time_s=6.0", "sensors.gyro.bias=0.04"])
    meta = {"scenario": sc.name, "controller": "pi-vanguard-scheduled"}
    inprocess.fly(sc, tmp_path / "f.mcap", "pi-vanguard-scheduled", meta)
    from_log = summary.summarize(tmp_path / "f.mcap")
    from_memory = summary.summarize(inprocess.fly_in_memory(sc, "pi-vanguard-scheduled", meta))
    assert _without(from_memory) == _without(from_log)
    assert from_memory["control_steps"] == 600 and from_memory["messages"]


# --- the campaign file ------------------------------------------------------------------------

HEAD = """\
scenario = "vanguard"
controllers = ["pi-vanguard-scheduled", "pi-vanguard"]
flights = 6
seed = 3
until = "apogee"

[overrides]
"timing.max_time_s" = 2.0
"""
DISPERSIONS = """
[dispersions]
"roll.misalignment" = { normal = [1e-5, 3e-6] }
"vehicle.dry_mass_kg" = { uniform = [4.9, 5.1] }
"motor.scale" = { normal = [1.0, 0.02] }
"""
CRITERIA = """
[criteria]
max_abs_roll_rate_rad_s = "< 1.0"
saturated_fraction = "<= 0.2"
"""


def write(tmp_path, text: str, name: str = "c.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


@pytest.fixture(scope="module")
def plan(tmp_path_factory):
    path = write(tmp_path_factory.mktemp("campaign"), HEAD + DISPERSIONS + CRITERIA)
    return make_plan(spec.load(str(path)))


def make_plan(c: spec.Campaign) -> Plan:
    checked = spec.check(c)
    name, files = _scenario_files(c)
    return Plan(c, checked.metrics, checked.seed_path, name, files,
                _fingerprint(c, checked, files))


def test_the_shipped_campaign_loads_and_checks():
    c = spec.load("vanguard-pi")
    assert c.flights == 500 and c.controllers == ("pi-vanguard-scheduled", "pi-vanguard")
    assert {d.path for d in c.dispersions} >= {"roll.misalignment", "motor.scale",
                                               "aero.drag_scale", "sensors.gyro.bias"}
    checked = spec.check(c)
    assert {k.metric for k in c.criteria} <= set(checked.metrics)
    assert checked.seed_path == "sensors.seed"
    assert spec.load("vanguard-pi", flights=20, until="landing").flights == 20


@pytest.mark.parametrize(("text", "names"), [
    ('[dispersions]\n"roll.misalignment" = { gauss = [1, 2] }',
     ["[dispersions] 'roll.misalignment'", "unknown distribution 'gauss'"]),
    ('[dispersions]\n"roll.misalignment" = { normal = [1e-5, -3e-6] }',
     ["'roll.misalignment'", "sigma must not be negative"]),
    ('[dispersions]\n"vehicle.dry_mass_kg" = { uniform = [5.1, 4.9] }',
     ["'vehicle.dry_mass_kg'", "low must not be above high"]),
    ('[dispersions]\n"sensors.seed" = { integers = [1.5, 9] }', ["'sensors.seed'", "whole"]),
    ('[dispersions]\n"motor.scale" = { normal = [1.0] }', ["'motor.scale'", "two finite"]),
    ('[dispersions]\n"motor.scale" = 1.0', ["'motor.scale'", "one distribution"]),
    ('[criteria]\nsaturated_fraction = "below 0.2"', ["[criteria] saturated_fraction",
                                                       "a comparison"]),
    ('[criteria]\nsaturated_fraction = "== 0.2"', ["[criteria] saturated_fraction"]),
    ("wind = 3", ["unknown entry 'wind'"]),
])
def test_a_bad_campaign_file_is_refused_naming_the_entry(tmp_path, text, names):
    path = write(tmp_path, text + "\n" + HEAD if not text.startswith("[") else HEAD + text)
    with pytest.raises(spec.CampaignError) as err:
        spec.load(str(path))
    assert "c.toml" in str(err.value)
    for name in names:
        assert name in str(err.value)


@pytest.mark.parametrize(("text", "names"), [
    ('[dispersions]\n"roll.misalignmen" = { normal = [1e-5, 3e-6] }',
     ["[dispersions] 'roll.misalignmen'", "no field 'misalignmen' in [roll]"]),
    ('[dispersions]\n"rudder.angle" = { normal = [0, 1] }',
     ["'rudder.angle'", "no field 'rudder'"]),
    ('[dispersions]\n"servo.model" = { normal = [1, 0.1] }',
     ["'servo.model'", "[servo] model: expected a string"]),
    ('[dispersions]\n"sensors.seed" = { normal = [1, 0.1] }',
     ["'sensors.seed'", "expected a whole number"]),
    ('[criteria]\npeak_abs_roll_rate_rad_s = "< 1.0"',
     ["[criteria] peak_abs_roll_rate_rad_s", "not a numeric field of the summary",
      "max_abs_roll_rate_rad_s"]),
    ('[criteria]\nend_reason = "< 1.0"', ["[criteria] end_reason"]),
    ('[overrides]\n"timing.max_time_s" = -1.0', ["[overrides] / until",
                                                 "[timing] max_time_s: must be positive"]),
    ('[overrides]\n"wind.speed_m_s" = 3.0', ["[overrides] / until", "no field 'wind'"]),
])
def test_what_the_scenario_refuses_is_named_before_any_flight(tmp_path, text, names):
    text = HEAD.replace('[overrides]\n"timing.max_time_s" = 2.0\n', "") + text
    c = spec.load(str(write(tmp_path, text)))
    with pytest.raises(spec.CampaignError) as err:
        spec.check(c)
    for name in names:
        assert name in str(err.value)


def test_an_unknown_controller_or_scenario_is_named(tmp_path):
    c = spec.load(str(write(tmp_path, HEAD.replace('"pi-vanguard"]', '"pi-vanguardd"]'))))
    with pytest.raises(spec.CampaignError, match="controllers: unknown controller "
                                                 "'pi-vanguardd'"):
        spec.check(c)
    c = spec.load(str(write(tmp_path, HEAD.replace('"vanguard"', '"vangaurd"'))))
    with pytest.raises(spec.CampaignError, match="scenario: unknown scenario 'vangaurd'"):
        spec.check(c)


def test_a_scenario_file_is_found_beside_the_campaign(tmp_path):
    from sitl_helpers import scenario_copy

    scenario_copy(tmp_path, name="mine.toml")
    c = spec.load(str(write(tmp_path, HEAD.replace('"vanguard"', '"mine.toml"'))))
    assert spec.check(c).seed_path == "sensors.seed"


# --- the dispersed values ---------------------------------------------------------------------


def test_a_flights_values_come_from_the_seed_and_its_index_alone(tmp_path):
    a = spec.load(str(write(tmp_path, HEAD + DISPERSIONS, "a.toml")))
    b = spec.load(str(write(tmp_path, HEAD.replace("flights = 6", "flights = 600")
                            + DISPERSIONS, "b.toml")))
    assert [a.values(i) for i in (5, 0, 3)] == [b.values(i) for i in (5, 0, 3)]
    assert a.values(0) != a.values(1) and a.flight_seed(0) != a.flight_seed(1)
    other = spec.load(str(write(tmp_path, HEAD.replace("seed = 3", "seed = 4") + DISPERSIONS,
                                "c.toml")))
    assert other.values(0) != a.values(0)


def test_adding_a_dispersion_leaves_the_others_values_as_they_were(tmp_path):
    a = spec.load(str(write(tmp_path, HEAD + DISPERSIONS, "a.toml")))
    more = DISPERSIONS + '"aero.drag_scale" = { normal = [1.0, 0.05] }\n'
    b = spec.load(str(write(tmp_path, HEAD + more, "b.toml")))
    for i in range(4):
        vb = b.values(i)
        assert "aero.drag_scale" in vb
        vb.pop("aero.drag_scale")
        assert vb == a.values(i)


def test_two_values_with_the_same_distribution_are_drawn_independently(tmp_path):
    import numpy as np

    c = spec.load(str(write(tmp_path, HEAD + """
[dispersions]
"motor.scale" = { normal = [1.0, 0.02] }
"aero.drag_scale" = { normal = [1.0, 0.02] }
""")))
    pairs = np.array([list(c.values(i).values()) for i in range(500)])
    assert abs(np.corrcoef(pairs.T)[0, 1]) < 0.15  # 3.4 sigma for independent draws


def test_draws_follow_their_distributions():
    n = 4000
    normal = spec.Dispersion("x", "normal", (2.0, 0.5))
    uniform = spec.Dispersion("y", "uniform", (-1.0, 3.0))
    ints = spec.Dispersion("z", "integers", (1, 4))
    xs = [normal.draw(s) for s in range(n)]
    mean = sum(xs) / n
    sd = math.sqrt(sum((x - mean) ** 2 for x in xs) / (n - 1))
    assert mean == pytest.approx(2.0, abs=4 * 0.5 / math.sqrt(n))
    assert sd == pytest.approx(0.5, rel=0.05)
    ys = [uniform.draw(s) for s in range(n)]
    assert -1.0 <= min(ys) < -0.9 and 2.9 < max(ys) <= 3.0
    zs = [ints.draw(s) for s in range(n)]
    assert set(zs) == {1, 2, 3, 4} and all(isinstance(z, int) for z in zs)
    assert spec.Dispersion("w", "normal", (1.5, 0.0)).draw(9) == 1.5


def test_every_flight_sets_its_values_its_noise_seed_and_the_fixed_overrides(plan):
    sets = plan.sets(4)
    assert "timing.max_time_s=2.0" in sets and "timing.until=apogee" in sets
    assert f"sensors.seed={plan.campaign.flight_seed(4)}" in sets
    values = plan.campaign.values(4)
    assert f"roll.misalignment={values['roll.misalignment']!r}" in sets


# --- criteria and the statistics --------------------------------------------------------------


def test_a_criterion_fails_on_a_missing_or_nan_value_and_ranks_the_worst():
    upper = spec.Criterion("m", "<", 1.0)
    lower = spec.Criterion("m", ">=", 2.0)
    assert upper.holds(0.5) and not upper.holds(1.0) and not upper.holds(math.nan)
    assert not upper.holds(None)
    assert lower.holds(2.0) and not lower.holds(1.9)
    assert upper.badness(3.0) > upper.badness(2.0)
    assert lower.badness(1.0) > lower.badness(2.0)


def test_the_pass_rate_interval_is_wilsons():
    r = report.pass_rate(45, 50)
    p, n, z = 0.9, 50, 1.959963984540054
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    assert r["rate"] == 0.9
    assert r["ci95"] == pytest.approx([centre - half, centre + half], rel=1e-9)
    assert report.pass_rate(20, 20)["ci95"][1] == 1.0 and report.pass_rate(0, 0)["rate"] is None


def test_paired_comparison_counts_the_flights_only_one_controller_passes():
    rows = [{"controller": k, "flight": f, "passed": ok}
            for f, (a, b) in enumerate([(1, 1), (1, 0), (1, 0), (1, 0), (0, 0), (0, 1)])
            for k, ok in (("a", bool(a)), ("b", bool(b)))]
    by = {k: [r for r in rows if r["controller"] == k] for k in ("a", "b")}
    (p,) = report.paired(by, ("a", "b"))
    assert (p["both_pass"], p["only_a_passes"], p["only_b_passes"], p["neither"]) == (1, 3, 1, 1)
    assert p["mcnemar_p"] == pytest.approx(0.625)  # two-sided binomial, 1 of 4 at 1/2


# --- a worker's flight ------------------------------------------------------------------------


def test_a_flights_row_is_what_arc_sitl_run_reports_for_it(plan):
    rows = fly_flight(plan, 2)
    assert [r["controller"] for r in rows] == list(plan.campaign.controllers)
    for row in rows:
        assert row["error"] is None and row["end_reason"] == "max_time"
        assert row["control_steps"] == 200.0
        assert row["passed"] == (row["max_abs_roll_rate_rad_s"] < 1.0
                                 and row["saturated_fraction"] <= 0.2)
        log, again = fly_log(plan, 2, row["controller"])
        assert same_row(again, row)
        assert log[:8] == b"\x89MCAP0\r\n"
    assert rows[0]["roll.misalignment"] == plan.campaign.values(2)["roll.misalignment"]


def test_a_drawn_value_the_scenario_refuses_fails_that_flight_with_its_reason(tmp_path):
    text = HEAD + '[dispersions]\n"vehicle.dry_mass_kg" = { uniform = [-3.0, 6.0] }\n'
    p = make_plan(spec.load(str(write(tmp_path, text))))
    rows = [r for i in range(6) for r in fly_flight(p, i)]
    bad = [r for r in rows if r["error"]]
    assert bad, "no draw outside (0, wet mass]: the test checks nothing"
    for r in bad:
        assert "[vehicle] dry_mass_kg" in r["error"] and not r["passed"]
        assert r["max_abs_roll_rate_rad_s"] is None and r["end_reason"] == "error"
    assert any(r["error"] is None for r in rows)


# --- the results store ------------------------------------------------------------------------


def _rows(plan, flights):
    from bridge.tools.campaign.flight import error_row

    return [[error_row(plan, {"flight": i, "controller": k, "seed": i,
                              **plan.campaign.values(i)}, f"e{i}")
             for k in plan.campaign.controllers] for i in flights]


def test_a_store_cut_short_keeps_every_complete_flight_and_resumes_after_it(tmp_path, plan):
    sch = store.schema(plan)
    with store.ResultStore(tmp_path, sch) as st:
        for rows in _rows(plan, [0, 3, 1]):
            st.append(rows)
        path = st.path
    data = path.read_bytes()
    path.write_bytes(data[:-40])  # killed while writing flight 1
    st = store.ResultStore(tmp_path, sch)
    assert st.done(plan.campaign.controllers) == {0, 3}
    for rows in _rows(plan, [1, 2, 4, 5]):
        st.append(rows)
    st.close()
    t = store.combine(tmp_path, sch, plan.campaign.flights, plan.campaign.controllers)
    keys = list(zip(t.column("flight").to_pylist(), t.column("controller").to_pylist(),
                    strict=True))
    assert keys == [(i, k) for i in range(6) for k in plan.campaign.controllers]
    back = pq.read_table(tmp_path / "results.parquet")
    assert back.equals(t) and (tmp_path / "results.csv").read_text().count("\n") == 13


def test_a_flight_with_a_row_missing_is_not_done(tmp_path, plan):
    sch = store.schema(plan)
    with store.ResultStore(tmp_path, sch) as st:
        st.append(_rows(plan, [0])[0][:1])
    assert store.ResultStore(tmp_path, sch).done(plan.campaign.controllers) == set()


def test_a_folder_that_holds_a_campaign_is_only_resumed_and_only_by_the_same_one(tmp_path):
    from bridge.tools.campaign.run import Options, _prepare_out

    path = write(tmp_path, HEAD + DISPERSIONS)
    out = tmp_path / "out"
    p = make_plan(spec.load(str(path)))
    _prepare_out(Options(str(path), out=out), p.campaign, p)
    assert (out / "manifest.json").is_file() and (out / "scenario" / "vanguard.toml").is_file()
    with pytest.raises(spec.CampaignError, match="already holds a campaign: --resume"):
        _prepare_out(Options(str(path), out=out), p.campaign, p)
    assert _prepare_out(Options(str(path), out=out, resume=True), p.campaign, p) == out
    copy = spec.load(str(out / "campaign.toml"))  # resumed from the folder's own copy
    assert _prepare_out(Options(str(out / "campaign.toml"), out=out, resume=True), copy,
                        make_plan(copy)) == out
    more = spec.load(str(path), flights=60)  # a campaign can grow
    assert _prepare_out(Options(str(path), out=out, resume=True), more, make_plan(more)) == out
    path.write_text(path.read_text().replace("seed = 3", "seed = 4"))
    other = make_plan(spec.load(str(path)))
    with pytest.raises(spec.CampaignError, match="holds another campaign"):
        _prepare_out(Options(str(path), out=out, resume=True), other.campaign, other)
    fresh = tmp_path / "new"  # --resume starts what it cannot find, so it can be retried
    assert _prepare_out(Options(str(path), out=fresh, resume=True), p.campaign, p) == fresh
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(spec.CampaignError, match="not empty, and holds no campaign"):
        _prepare_out(Options(str(path), out=tmp_path / "other", resume=True), p.campaign, p)
    with pytest.raises(spec.CampaignError, match="--resume needs the --out folder"):
        _prepare_out(Options(str(path), resume=True), p.campaign, p)
