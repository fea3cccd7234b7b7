"""Scenario layer: the parameter table, presets, bundled scenarios, TOML/JSON round trips, and
the promise that every bad input ends in a ScenarioError naming the field, the value and the
allowed range."""

from __future__ import annotations

import json
import math
import pickle
import string
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flockz.model.scenario import (
    CROSS_RULES,
    DEFAULTS,
    GROUPS,
    PARAMETERS,
    PRESETS,
    IntruderPlan,
    Scenario,
    ScenarioError,
    ScheduleEvent,
    format_parameter_table,
)

# docs/model.md section 8, group by group, in its order.
MODEL_GROUPS = {
    "alignment": ["g_ali", "a_ali", "d0_ali", "l_ali"],
    "attraction": ["g_att", "a_att", "d0_att", "l_att"],
    "speed": ["g_acc", "d0_v", "l_acc", "v0", "v_min", "v_max"],
    "vertical": ["g_z", "d0_z", "a_z", "l_z", "sigma_z", "vz_max"],
    "wall": ["arena", "r_a", "g_w", "l_w", "e_w1", "e_w2", "z_min", "z_max", "g_zw", "dz_w"],
    "navigation": ["z_alt", "g_perp", "g_par", "g_nav", "phi_target"],
    "intruder": ["g_rep", "l_rep", "g_zi", "v_i", "z_i", "r_i", "d_lock", "t_pause"],
    "neighbours": ["k", "t_share", "t_forget", "dead_reckoning"],
    "rates": ["dt_c", "h", "tau", "omega_max"],
    "noise": ["n_phi", "n_v", "n_z", "sigma_gps", "sigma_wind", "tau_wind"],
    "comms": ["l0", "jitter", "loss_model", "p_loss", "p_gb", "p_bg", "p_bad", "r_comm"],
    "metrics": ["t_skip", "d_col", "r_init"],
}

MODEL_DEFAULTS: dict[str, Any] = {
    "g_ali": 0.2, "a_ali": 0.6, "d0_ali": 2.0, "l_ali": 3.0,
    "g_att": 0.5, "a_att": -0.33, "d0_att": 3.0, "l_att": 5.0,
    "g_acc": 0.3, "d0_v": 3.5, "l_acc": 2.5, "v0": 1.0, "v_min": 0.2, "v_max": 2.0,
    "g_z": 0.2, "d0_z": 2.0, "a_z": 1.0, "l_z": 5.0, "sigma_z": 2.0, "vz_max": 1.0,
    "arena": True, "r_a": 25.0, "g_w": 1.5, "l_w": 2.5, "e_w1": 1.0, "e_w2": 0.25,
    "z_min": 5.0, "z_max": 15.0, "g_zw": 0.5, "dz_w": 1.0,
    "z_alt": 10.0, "g_perp": 0.5, "g_par": 0.1, "g_nav": 0.0, "phi_target": 0.0,
    "g_rep": 1.2, "l_rep": 4.0, "g_zi": 1.0, "v_i": 2.0, "z_i": 10.0, "r_i": 30.0,
    "d_lock": 10.0, "t_pause": 30.0,
    "k": 2, "t_share": 0.5, "t_forget": 5.0, "dead_reckoning": False,
    "dt_c": 0.5, "h": 0.05, "tau": 1.119, "omega_max": 2.0,
    "n_phi": 0.0035, "n_v": 0.01, "n_z": 0.05, "sigma_gps": 0.0, "sigma_wind": 0.0,
    "tau_wind": 2.0,
    "l0": 0.0, "jitter": 0.0, "loss_model": "none", "p_loss": 0.0, "p_gb": 0.05, "p_bg": 0.5,
    "p_bad": 0.5, "r_comm": math.inf,
    "t_skip": 60.0, "d_col": 0.5, "r_init": 5.0,
}

FIELD_CHANGES = {"t_share": 1.0, "sigma_gps": 0.1, "sigma_wind": 0.3, "tau_wind": 2.0,
                 "l0": 0.1, "jitter": 0.2, "loss_model": "bernoulli", "p_loss": 0.05}

BUILTINS = ["demo", "field", "intruder", "paper-sim", "ramp", "switching", "transect-point"]


def error_of(text: str, source: str = "t.toml") -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        Scenario.from_toml(text, source=source)
    return info.value


# ---- the parameter table --------------------------------------------------------------------


def test_parameter_table_has_model_md_names_groups_and_order():
    assert dict(GROUPS) == {g: tuple(names) for g, names in MODEL_GROUPS.items()}
    assert list(PARAMETERS) == [n for names in MODEL_GROUPS.values() for n in names]


def test_parameter_defaults_are_model_md_section_8():
    assert dict(DEFAULTS) == MODEL_DEFAULTS
    for name, value in DEFAULTS.items():
        assert type(value) is PARAMETERS[name].type, name


def test_parameter_types():
    types = {name: p.type for name, p in PARAMETERS.items()}
    assert types.pop("k") is int
    assert types.pop("arena") is bool and types.pop("dead_reckoning") is bool
    assert types.pop("loss_model") is str
    assert set(types.values()) == {float}
    assert PARAMETERS["loss_model"].choices == ("none", "bernoulli", "gilbert_elliott")


def test_every_default_passes_its_own_range_and_the_cross_rules():
    for p in PARAMETERS.values():
        assert p.check(p.default) == p.default
        assert p.unit is not None and p.description
    for preset in PRESETS.values():
        for rule in CROSS_RULES:
            assert rule.check(preset, 10) is None, rule.fields


def test_only_attitude_anisotropies_may_be_negative():
    # docs/model.md's sign conventions: gains are intensities; a_att is -0.33 by default.
    for name, p in PARAMETERS.items():
        if p.type is float and p.lo < 0:
            assert name in {"a_ali", "a_att", "e_w1", "e_w2", "phi_target"}, name
    assert PARAMETERS["a_att"].contains(-1.0) and not PARAMETERS["a_att"].contains(-1.01)


def test_parameter_table_renders_as_markdown():
    text = format_parameter_table()
    assert text.count("\n") == len(PARAMETERS) + 2
    assert "| alignment | `g_ali` | float | 0.2 | [0, 10] | rad/s |" in text


# ---- presets and bundled scenarios ------------------------------------------------------------


def test_paper_sim_preset_is_the_table_defaults():
    s = Scenario.from_preset("paper-sim")
    assert dict(s.params) == MODEL_DEFAULTS
    assert (s.name, s.agents, s.duration, s.record_every) == ("paper-sim", 10, 300.0, 1)
    assert s.schedule == () and s.intruder is None


def test_field_preset_changes_exactly_the_sim_to_real_gap():
    s = Scenario.from_preset("field")
    assert {k: v for k, v in s.params.items() if v != DEFAULTS[k]} == {
        k: v for k, v in FIELD_CHANGES.items() if v != DEFAULTS[k]}
    assert all(s.params[k] == v for k, v in FIELD_CHANGES.items())


def test_preset_takes_scenario_fields_and_parameters_as_overrides():
    s = Scenario.from_preset("field", agents=20, duration=60, g_ali=0.1, params={"g_att": 0.6})
    assert (s.preset, s.agents, s.duration) == ("field", 20, 60.0)
    assert s.params["g_ali"] == 0.1 and s.params["g_att"] == 0.6
    assert s.params["loss_model"] == "bernoulli"
    with pytest.raises(ScenarioError, match=r"g_aly.*did you mean 'g_ali'"):
        Scenario.from_preset("paper-sim", g_aly=0.1)
    with pytest.raises(ScenarioError, match=r"preset.*'feild'.*'paper-sim', 'field'"):
        Scenario.from_preset("feild")


def test_builtin_names():
    assert Scenario.builtin_names() == BUILTINS


@pytest.mark.parametrize("name", BUILTINS)
def test_every_builtin_loads_and_round_trips(name):
    s = Scenario.builtin(name)
    assert s.name == name and s.description
    assert Scenario.from_toml(s.to_toml()) == s
    assert Scenario.from_dict(s.to_dict()) == s
    assert s.tick_count() * s.params["dt_c"] == pytest.approx(s.duration)


def test_builtin_files_have_a_comment_header_naming_their_figure():
    from importlib import resources

    folder = resources.files("flockz") / "scenarios"
    for name in BUILTINS:
        text = (folder / f"{name}.toml").read_text(encoding="utf-8")
        assert text.startswith(f"# {name}:")
        assert "Figure" in text.split("\n\n")[0] or "README" in text.split("\n\n")[0]


def test_builtin_steady_runs():
    paper = Scenario.builtin("paper-sim")
    assert (paper.agents, paper.duration, paper.params["g_ali"], paper.params["g_att"]) == (
        10, 300.0, 0.2, 0.5)
    demo = Scenario.builtin("demo")
    assert (demo.agents, demo.duration) == (10, 120.0)
    transect = Scenario.builtin("transect-point")
    assert (transect.params["g_ali"], transect.params["g_att"], transect.duration) == (
        0.1, 0.5, 300.0)
    field = Scenario.builtin("field")
    assert field.preset == "field" and dict(field.params) == dict(PRESETS["field"])


def test_builtin_ramp_steps_g_ali_by_exact_decimal_increments():
    s = Scenario.builtin("ramp")
    assert s.params["g_att"] == 0.5
    assert [e.t for e in s.schedule] == [60.0 * n for n in range(17)]
    assert [e.value for e in s.schedule] == [round(0.025 * n, 3) for n in range(17)]
    assert s.schedule[3].value == 0.075  # not 0.07500000000000001
    assert {e.param for e in s.schedule} == {"g_ali"}


def test_builtin_switching_alternates_twenty_times():
    s = Scenario.builtin("switching")
    values = [e.value for e in s.schedule]
    assert values == [0.075, 0.4] * 10 + [0.075]
    assert len(values) - 1 == 20
    assert [e.t for e in s.schedule] == [60.0 * n for n in range(21)]
    assert s.duration == 1260.0


def test_builtin_intruder():
    s = Scenario.builtin("intruder")
    assert s.params["g_ali"] == 0.1
    assert s.intruder == IntruderPlan(start=60.0, attack_angles=tuple(float(a) for a in
                                                                      range(0, 360, 45)),
                                      approaches=8)


def test_unknown_builtin():
    with pytest.raises(ScenarioError, match=r"'rmap'.*did you mean 'ramp'"):
        Scenario.builtin("rmap")
    with pytest.raises(ScenarioError):
        Scenario.builtin("../scenario")


# ---- derived scenarios, rounding, immutability --------------------------------------------


def test_with_params_returns_a_new_validated_scenario():
    s = Scenario.builtin("paper-sim")
    t = s.with_params(g_ali=0.3, k=3)
    assert (t.params["g_ali"], t.params["k"], s.params["g_ali"]) == (0.3, 3, 0.2)
    with pytest.raises(ScenarioError, match=r"params\.g_ali: 11\.0 is out of range.*\[0, 10\]"):
        s.with_params(g_ali=11.0)
    with pytest.raises(ScenarioError, match=r"params\.g_alli.*did you mean 'g_ali'"):
        s.with_params(g_alli=0.1)


def test_with_params_accepts_numpy_numbers():
    np = pytest.importorskip("numpy")
    s = Scenario.from_preset("paper-sim").with_params(g_ali=np.float32(0.25), k=np.int64(3))
    assert s.params["g_ali"] == 0.25 and type(s.params["g_ali"]) is float
    assert s.params["k"] == 3 and type(s.params["k"]) is int


def test_replace_revalidates_and_rebases_a_preset_change():
    s = Scenario.from_preset("paper-sim", g_ali=0.1)
    field = s.replace(preset="field")
    assert field.params["g_ali"] == 0.1 and field.params["p_loss"] == 0.05
    assert s.replace(params={"g_att": 0.7}).params["g_ali"] == 0.2
    assert s.replace(agents=20, intruder=IntruderPlan(start=10.0)).intruder.start == 10.0
    assert s.replace(intruder=None).intruder is None
    with pytest.raises(ScenarioError, match="agents: 1 is out of range"):
        s.replace(agents=1)
    with pytest.raises(ScenarioError, match=r"agnets.*did you mean 'agents'"):
        s.replace(agnets=3)


def test_shortening_a_scheduled_run_drops_the_events_after_its_end():
    s = Scenario.builtin("switching").replace(duration=200.0)
    assert [e.t for e in s.schedule] == [0.0, 60.0, 120.0, 180.0]
    # A file is strict: an event after the end is a mistake, not something to cut.
    err = error_of('duration = 100\n[[schedule]]\nt = 120\nparam = "g_ali"\nvalue = 0.1')
    assert err.path == "schedule[0].t"


def test_a_long_list_of_problems_is_shortened_in_the_message():
    events = "".join(f'[[schedule]]\nt = {400 + n}\nparam = "g_ali"\nvalue = 0.1\n'
                     for n in range(30))
    err = error_of(events)
    assert len(err.issues) == 30
    assert str(err).count("\n") == 21 and "and 10 more" in str(err)


def test_direct_construction_validates_and_fills_the_preset():
    s = Scenario("direct", preset="field", params={"g_ali": 0.1},
                 schedule=[(10, "g_ali", 0.3)])
    assert s.params["loss_model"] == "bernoulli"
    assert s.schedule == (ScheduleEvent(10.0, "g_ali", 0.3),)
    with pytest.raises(ScenarioError, match="agents"):
        Scenario("bad", agents=1)


def test_params_cannot_be_mutated_behind_validation():
    s = Scenario.from_preset("paper-sim")
    with pytest.raises(TypeError):
        s.params["g_ali"] = 100.0  # type: ignore[index]
    with pytest.raises(AttributeError):
        s.agents = 3  # type: ignore[misc]


def test_scenarios_pickle_hash_and_compare():
    s = Scenario.builtin("intruder")
    assert pickle.loads(pickle.dumps(s)) == s
    assert hash(Scenario.builtin("intruder")) == hash(s)
    assert s != s.with_params(g_ali=0.2)
    err = error_of("agents = 1")
    again = pickle.loads(pickle.dumps(err))
    assert again.issues == err.issues and str(again) == str(err)


@pytest.mark.parametrize(("duration", "dt_c", "kept"), [
    (300.0, 0.5, 300.0),      # a whole number of ticks is kept
    (0.3, 0.1, 0.3),          # within 1e-9 of 3 ticks: kept as written, not 3 * 0.1
    (300.2, 0.5, 300.5),      # otherwise extended to the next tick
    (0.01, 0.5, 0.5),         # at least one tick
])
def test_duration_is_rounded_up_to_a_whole_tick(duration, dt_c, kept):
    s = Scenario.from_preset("paper-sim", duration=duration, dt_c=dt_c, h=dt_c / 10, t_share=dt_c)
    assert s.duration == kept
    assert s.tick_count() == round(kept / dt_c)
    assert Scenario.from_toml(s.to_toml()).duration == kept


def test_schedule_is_sorted_stably_by_time():
    s = Scenario.from_preset("paper-sim", schedule=[
        {"t": 20, "param": "g_ali", "value": 0.3},
        {"t": 10, "param": "g_att", "value": 0.6},
        {"t": 10, "param": "g_ali", "value": 0.1},
    ])
    assert [(e.t, e.param) for e in s.schedule] == [(10.0, "g_att"), (10.0, "g_ali"),
                                                    (20.0, "g_ali")]


def test_ramp_descends_and_stops_at_the_end_of_the_run():
    text = ('duration = 150\n[ramp]\nparam = "g_ali"\nstart = 0.3\nstep = -0.1\nevery = 60\n'
            'stop = 0\n')
    s = Scenario.from_toml(text)
    assert [(e.t, e.value) for e in s.schedule] == [(0.0, 0.3), (60.0, 0.2), (120.0, 0.1)]


def test_schedule_ramp_and_switching_combine():
    text = ('duration = 120\n[ramp]\nparam = "g_ali"\nstart = 0\nstep = 0.1\nevery = 60\n'
            'stop = 1\n[switching]\nparam = "g_att"\nvalues = [0.5, 0.6]\nevery = 30\n'
            '[[schedule]]\nt = 90\nparam = "l0"\nvalue = 0.2\n')
    s = Scenario.from_toml(text)
    assert [(e.t, e.param) for e in s.schedule] == [
        (0.0, "g_ali"), (0.0, "g_att"), (30.0, "g_att"), (60.0, "g_ali"), (60.0, "g_att"),
        (90.0, "l0"), (90.0, "g_att")]


# ---- TOML and JSON ---------------------------------------------------------------------------


def test_to_toml_round_trips_awkward_values():
    s = Scenario.from_preset("paper-sim", description='quote " backslash \\ tab\t nl\n del\x7f é 𝛾',
                        g_ali=0.1 + 0.2, phi_target=-math.pi, sigma_gps=5e-324, r_comm=math.inf,
                        intruder=IntruderPlan(start=61.5, attack_angles=(-45.0, 0.1),
                                              approaches=3),
                        schedule=[(299.5, "l0", 12.5), (0, "p_loss", 1.0)])
    text = s.to_toml()
    assert "r_comm = inf" in text
    back = Scenario.from_toml(text)
    assert back == s
    assert back.params["g_ali"] == 0.30000000000000004


def test_to_json_is_the_engine_contract():
    s = Scenario.from_preset("paper-sim", name="json", agents=12, duration=100, record_every=4,
                        g_ali=0.1 + 0.2,
                        intruder=IntruderPlan(start=20.0, attack_angles=(0.0, 90.0, 315.0),
                                              approaches=0),
                        schedule=[(50, "g_ali", 0.4), (10, "p_loss", 0.25),
                                  (50, "l0", 0.125)])
    data = json.loads(s.to_json())
    assert list(data) == ["name", "agents", "duration", "record_every", "params", "schedule",
                          "intruder"]
    assert (data["name"], data["agents"], data["duration"], data["record_every"]) == (
        "json", 12, 100.0, 4)
    assert set(data["params"]) == set(PARAMETERS)
    assert data["params"]["r_comm"] is None  # unlimited
    assert data["params"]["g_ali"] == 0.30000000000000004  # floats survive exactly
    assert data["params"]["k"] == 2 and data["params"]["arena"] is True
    assert data["params"]["loss_model"] == "none"
    assert data["schedule"] == [{"t": 10.0, "param": "p_loss", "value": 0.25},
                                {"t": 50.0, "param": "g_ali", "value": 0.4},
                                {"t": 50.0, "param": "l0", "value": 0.125}]
    assert data["intruder"] == {"start": 20.0,
                                "attack_angles": [0.0, math.pi / 2, math.radians(315.0)],
                                "approaches": 0}
    assert json.loads(Scenario.from_preset("paper-sim").to_json())["intruder"] is None
    assert "NaN" not in s.to_json() and "Infinity" not in s.to_json()


def test_the_json_written_once_is_each_scenarios_own():
    # The text is kept on the scenario after its first writing: a scenario derived from it (new
    # parameters, another size, a pickled copy) has its own text, never the one kept.
    s = Scenario.from_preset("paper-sim", g_ali=0.1)
    first = s.to_json()
    assert s.to_json() is first
    derived = {"with_params": s.with_params(g_ali=0.3), "replace": s.replace(agents=12),
               "pickled": pickle.loads(pickle.dumps(s))}
    assert json.loads(derived["with_params"].to_json())["params"]["g_ali"] == 0.3
    assert json.loads(derived["replace"].to_json())["agents"] == 12
    assert derived["pickled"].to_json() == first
    for how, d in derived.items():
        assert d.to_json() == Scenario.from_toml(d.to_toml()).to_json(), how
    assert json.loads(s.to_json())["params"]["g_ali"] == 0.1


def test_defaults_match_rust_core():
    core = pytest.importorskip("flockz._core")
    rust = json.loads(core.default_params_json())
    ours = {k: (None if v == math.inf else v) for k, v in DEFAULTS.items()}
    assert sorted(rust) == sorted(ours), "parameter names differ between Rust and Python"
    assert {k: v for k, v in rust.items() if v != ours[k]} == {}


def test_engine_can_set_exactly_the_schedulable_parameters():
    core = pytest.importorskip("flockz._core")
    for name, p in PARAMETERS.items():
        if p.type is not float:
            continue
        doc = json.loads(Scenario.from_preset("paper-sim").to_json())
        value = p.default if math.isfinite(p.default) else 100.0
        doc["schedule"] = [{"t": 1.0, "param": name, "value": value}]
        try:
            core.check_scenario_json(json.dumps(doc))
            accepted = True
        except ValueError:
            accepted = False
        assert accepted == p.schedulable, name


@pytest.mark.parametrize("name", BUILTINS)
def test_engine_accepts_every_builtin(name):
    core = pytest.importorskip("flockz._core")
    s = Scenario.builtin(name)
    back = json.loads(core.check_scenario_json(s.to_json()))
    assert back["agents"] == s.agents and back["duration"] == s.duration
    assert back["schedule"] == json.loads(s.to_json())["schedule"]


# ---- errors: field path, bad value and allowed range in every message --------------------------

ERRORS = [
    # (TOML text, substrings the message must contain)
    ('agents = 1', ["t.toml", "agents", "1", "[2, 100000]"]),
    ('agents = 200000', ["agents", "200000", "[2, 100000]"]),
    ('agents = true', ["agents", "true", "integer", "[2, 100000]"]),
    ('agents = 10.0', ["agents", "10.0", "integer", "[2, 100000]"]),
    ('duration = -5', ["duration", "-5", "(0, 10000000] s"]),
    ('duration = nan', ["duration", "nan", "(0, 10000000]"]),
    ('record_every = 0', ["record_every", "0", "[1, 1000000000]"]),
    ('preset = "feild"', ["preset", "'feild'", "'paper-sim', 'field'", "did you mean 'field'"]),
    ('name = "a b"', ["name", "'a b'", "A-Z a-z 0-9 _ . -"]),
    ('name = 3', ["name", "3", "string"]),
    ('nmae = "x"', ["nmae", "unknown field", "did you mean 'name'"]),
    ('[params]\ng_aly = 0.1', ["params.g_aly", "unknown", "did you mean 'g_ali'"]),
    ('[params]\ng_ali = -0.1', ["params.g_ali", "-0.1", "[0, 10] rad/s"]),
    ('[params]\ng_ali = "0.1"', ["params.g_ali", "'0.1'", "number", "[0, 10]"]),
    ('[params]\ng_ali = true', ["params.g_ali", "true", "number", "[0, 10]"]),
    ('[params]\ng_ali = nan', ["params.g_ali", "nan", "[0, 10]"]),
    ('[params]\ng_ali = inf', ["params.g_ali", "inf", "[0, 10]"]),
    ('[params]\na_att = -1.5', ["params.a_att", "-1.5", "[-1, 1]"]),
    ('[params]\nl_ali = 0', ["params.l_ali", "0.0", "(0, 1000] m"]),
    ('[params]\nd0_att = -3', ["params.d0_att", "-3.0", "(0, 1000] m"]),
    ('[params]\ntau = 0', ["params.tau", "0.0", "(0, 100] s"]),
    ('[params]\nn_phi = -0.1', ["params.n_phi", "-0.1", "[0, 100] rad/s"]),
    ('[params]\np_loss = 1.5', ["params.p_loss", "1.5", "[0, 1]"]),
    ('[params]\nk = 0', ["params.k", "0", "integer in [1, 100000]"]),
    ('[params]\nk = 2.0', ["params.k", "2.0", "integer"]),
    ('[params]\narena = 1', ["params.arena", "1", "true or false"]),
    ('[params]\nloss_model = "bernouli"',
     ["params.loss_model", "'bernouli'", "'none', 'bernoulli', 'gilbert_elliott'",
      "did you mean 'bernoulli'"]),
    ('[params]\nr_comm = -inf', ["params.r_comm", "-inf", "(0, inf] m"]),
    ('[params]\nr_comm = 0', ["params.r_comm", "0.0", "(0, inf] m"]),
    ('[params]\nphi_target = 4', ["params.phi_target", "4.0", "[-pi, pi] rad"]),
    ('[params]\nt_forget = 0', ["params.t_forget", "0.0", "(0, 100000] s"]),
    ('params = 3', ["params", "3", "table"]),
    # cross-field rules name every field involved
    ('[params]\nv0 = 3.0', ["params.v_min, params.v0, params.v_max", "3.0", "v_min <= v0 <= v_max"]),
    ('[params]\nz_alt = 20', ["params.z_min, params.z_alt, params.z_max", "20.0", "z_min < z_alt"]),
    ('[params]\nh = 0.03', ["params.dt_c, params.h", "0.03", "whole number"]),
    ('[params]\nh = 0.6', ["params.dt_c, params.h", "0.6", "whole number"]),
    ('[params]\nt_share = 0.75', ["params.t_share, params.dt_c", "0.75", "whole number"]),
    ('[params]\nt_forget = 0.25', ["params.t_forget, params.t_share", "0.25", "t_forget >= t_share"]),
    ('[params]\nd_lock = 40', ["params.d_lock, params.r_i", "40.0", "d_lock < r_i"]),
    ('[params]\nr_init = 30', ["params.arena, params.r_init, params.r_a", "30.0", "r_init < r_a"]),
    ('agents = 100', ["agents, params.r_init", "100", "r_init >= 9.9"]),
    # schedule
    ('[[schedule]]\nt = 400\nparam = "g_ali"\nvalue = 0.1', ["schedule[0].t", "400.0", "[0, 300] s"]),
    ('[[schedule]]\nt = -1\nparam = "g_ali"\nvalue = 0.1', ["schedule[0].t", "-1.0", "[0, 300] s"]),
    ('[[schedule]]\nt = 1\nparam = "g_alli"\nvalue = 0.1',
     ["schedule[0].param", "'g_alli'", "did you mean 'g_ali'", "schedulable: g_ali"]),
    ('[[schedule]]\nt = 1\nparam = "k"\nvalue = 3',
     ["schedule[0].param", "'k'", "int parameter", "schedulable: g_ali"]),
    ('[[schedule]]\nt = 1\nparam = "dt_c"\nvalue = 1.0',
     ["schedule[0].param", "'dt_c'", "fixed for the whole run"]),
    ('[[schedule]]\nt = 1\nparam = "g_ali"\nvalue = 12',
     ["schedule[0].value", "12.0", "g_ali", "[0, 10] rad/s"]),
    ('[[schedule]]\nt = 1\nparam = "g_ali"\nvalue = 0.1\n'
     '[[schedule]]\nt = 2\nparam = "g_ali"\nvalue = 0.1\n'
     '[[schedule]]\nt = 3\nparam = "g_ali"\n',
     ["schedule[2].value", "missing required field 'value'"]),
    ('[[schedule]]\nt = 1\nparam = "g_ali"\nvalue = 0.1\nvaleu = 2',
     ["schedule[0].valeu", "did you mean 'value'"]),
    ('[[schedule]]\nt = 1\nparam = "tau"\nvalue = 1.0',
     ["schedule[0].param", "'tau'", "fixed for the whole run", "schedulable: g_ali"]),
    ('[params]\nv_max = 1.5\n[[schedule]]\nt = 10\nparam = "v0"\nvalue = 1.75',
     ["schedule[0]", "t = 10.0", "params.v_min, params.v0, params.v_max", "1.75"]),
    ('[[schedule]]\nt = 10\nparam = "z_alt"\nvalue = 4.0',
     ["schedule[0]", "t = 10.0", "params.z_min, params.z_alt, params.z_max", "4.0"]),
    ('[[schedule]]\nt = 1\nparam = "g_ali"\nvalue = 0.1\n'
     '[[schedule]]\nt = 1\nparam = "g_ali"\nvalue = 0.2',
     ["schedule[1]", "g_ali", "t = 1.0", "schedule[0] already sets"]),
    ('schedule = 5', ["schedule", "5", "list of events"]),
    # ramp
    ('[ramp]\nparam = "g_ali"\nstart = 0\nstep = 0\nevery = 60\nstop = 1',
     ["ramp.step", "0.0", "other than 0"]),
    ('[ramp]\nparam = "g_ali"\nstart = 0\nstep = 0.1\nevery = 0\nstop = 1',
     ["ramp.every", "0.0", "(0, 10000000] s"]),
    ('[ramp]\nparam = "g_ali"\nstart = 0.5\nstep = 0.1\nevery = 60\nstop = 0.1',
     ["ramp.stop", "0.1", "0.5", "stop >= start"]),
    ('[ramp]\nparam = "g_ali"\nstart = -1\nstep = 0.1\nevery = 60\nstop = 1',
     ["ramp.start", "-1.0", "[0, 10] rad/s"]),
    ('[ramp]\nparam = "g_ali"\nstart = 0\nstep = 1\nevery = 1\nstop = 100',
     ["ramp (value at t = 11.0 s)", "11.0", "[0, 10] rad/s"]),
    ('[ramp]\nparam = "g_ali"\nstart = 0\nstep = 1e-9\nevery = 1e-6\nstop = 1',
     ["ramp", "events", "at most 100000"]),
    ('[ramp]\nparam = "g_ali"\nstart = 0\nstep = 0.1\nevery = 60',
     ["ramp.stop", "missing required field 'stop'"]),
    ('[ramp]\nparam = "r_comm"\nstart = 10\nstep = 1\nevery = 60\nstop = 1e9',
     ["ramp.param", "'r_comm'", "fixed for the whole run"]),
    # switching
    ('[switching]\nparam = "g_ali"\nvalues = [0.1]\nevery = 60',
     ["switching.values", "1 value", "2-1000", "[0, 10]"]),
    ('[switching]\nparam = "g_ali"\nvalues = [0.1, 20]\nevery = 60',
     ["switching.values[1]", "20.0", "[0, 10] rad/s"]),
    ('[switching]\nparam = "g_ali"\nvalues = [0.1, 0.1]\nevery = 60',
     ["switching.values[1]", "0.1", "must change"]),
    ('[switching]\nparam = "g_ali"\nvalues = [0.1, 0.2]\nevery = -60',
     ["switching.every", "-60.0", "(0, 10000000] s"]),
    ('[switching]\nparam = "k"\nvalues = [1, 2]\nevery = 60',
     ["switching.param", "'k'", "int parameter"]),
    # intruder
    ('[intruder]\nattack_angles = [0, 400]', ["intruder.attack_angles[1]", "400.0",
                                               "[-360, 360] degrees"]),
    ('[intruder]\nattack_angles = []', ["intruder.attack_angles", "0 angles", "[-360, 360]"]),
    ('[intruder]\nattack_angles = 45', ["intruder.attack_angles", "45", "[-360, 360]"]),
    ('[intruder]\nstart = 300', ["intruder.start", "300.0", "[0, 300) s"]),
    ('[intruder]\napproaches = -1', ["intruder.approaches", "-1", "[0, 1000000]"]),
    ('[intruder]\nenabled = "yes"', ["intruder.enabled", "'yes'", "true or false"]),
    ('[intruder]\nangles = [0]', ["intruder.angles", "did you mean 'attack_angles'"]),
    # malformed TOML, with tomllib's position
    ('agents = \nname = "x"', ["t.toml", "invalid TOML", "line 1"]),
    ('name = "x"\n[params\n', ["t.toml", "invalid TOML", "line 2"]),
]


@pytest.mark.parametrize(("text", "expected"), ERRORS)
def test_errors_name_the_field_the_value_and_the_range(text, expected):
    message = str(error_of(text))
    for part in expected:
        assert part in message, f"{part!r} not in {message!r}"


def test_all_problems_of_a_document_are_reported_together():
    err = error_of('agents = 1\n[params]\ng_ali = -1\nk = 0\n')
    assert [i.path for i in err.issues] == ["agents", "params.g_ali", "params.k"]
    assert str(err).startswith("t.toml: 3 problems:")
    assert err.path == "agents" and err.source == "t.toml"
    assert isinstance(err, ValueError)


def test_errors_from_a_file_name_the_file(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text('[params]\ng_ali = 42\n', encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"broken\.toml: params\.g_ali: 42\.0"):
        Scenario.load(path)
    with pytest.raises(ScenarioError, match=r"missing\.toml: cannot read"):
        Scenario.load(tmp_path / "missing.toml")
    path.write_bytes(b'name = "\xff"\n')
    with pytest.raises(ScenarioError, match=r"broken\.toml: not valid UTF-8 at byte 8"):
        Scenario.load(path)


def test_load_names_a_scenario_after_its_file(tmp_path):
    path = tmp_path / "my run.toml"
    path.write_text("agents = 5\n", encoding="utf-8")
    s = Scenario.load(path)
    assert (s.name, s.agents) == ("my-run", 5)


def test_from_dict_rejects_non_tables_and_non_string_keys():
    with pytest.raises(ScenarioError, match="expected a table"):
        Scenario.from_dict([1, 2])  # type: ignore[arg-type]
    with pytest.raises(ScenarioError, match="keys must be strings"):
        Scenario.from_dict({1: 2})  # type: ignore[dict-item]
    with pytest.raises(ScenarioError, match="too large"):
        Scenario.from_dict({"duration": 10**400})


# ---- fuzzing: any input ends in a Scenario or a ScenarioError ---------------------------------

KNOWN_KEYS = ["name", "description", "preset", "agents", "duration", "record_every", "params",
              "schedule", "ramp", "switching", "intruder", "t", "param", "value", "start", "step",
              "every", "stop", "values", "enabled", "attack_angles", "approaches",
              *PARAMETERS]
keys = st.sampled_from(KNOWN_KEYS) | st.text(max_size=8)
scalars = (st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=12)
           | st.binary(max_size=4) | st.sampled_from(KNOWN_KEYS + ["paper-sim", "field"])
           | st.datetimes() | st.fractions() | st.decimals())
anything = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4)
                        | st.tuples(inner, inner, inner)
                        | st.dictionaries(keys, inner, max_size=5), max_leaves=25)
numbers_ = st.integers(-10, 2000) | st.floats(-1e3, 1e4) | st.sampled_from([0.0, 0.025, 60.0])
event = st.fixed_dictionaries({}, optional={
    "t": numbers_, "param": st.sampled_from(list(PARAMETERS)), "value": numbers_ | scalars})
near_valid = st.fixed_dictionaries({}, optional={
    "name": st.text(max_size=5) | st.just("ok"),
    "preset": st.sampled_from(["paper-sim", "field", "x"]),
    "agents": st.integers(-2, 60),
    "duration": numbers_,
    "record_every": st.integers(-1, 5),
    "params": st.dictionaries(st.sampled_from(list(PARAMETERS)), numbers_ | scalars,
                              max_size=6),
    "schedule": st.lists(event, max_size=4),
    "ramp": st.fixed_dictionaries({}, optional={k: numbers_ for k in
                                                ("start", "step", "every", "stop")}
                                  ).map(lambda d: {"param": "g_ali", **d}),
    "switching": st.fixed_dictionaries({"param": st.sampled_from(["g_ali", "r_comm", "k"]),
                                        "values": st.lists(numbers_, max_size=4),
                                        "every": numbers_}),
    "intruder": st.fixed_dictionaries({}, optional={
        "enabled": st.booleans(), "start": numbers_, "attack_angles": st.lists(numbers_,
                                                                                max_size=3),
        "approaches": st.integers(-1, 5)}),
})

FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def only_scenario_errors(build: Any) -> None:
    try:
        s = build()
    except ScenarioError as err:
        assert str(err)  # the message renders
        return
    # Whatever is accepted must be complete and writable both ways.
    assert set(s.params) == set(PARAMETERS)
    assert Scenario.from_toml(s.to_toml()) == s
    json.loads(s.to_json())


@FUZZ
@given(st.dictionaries(keys, anything, max_size=6))
def test_fuzz_random_dicts_raise_only_scenario_errors(doc):
    only_scenario_errors(lambda: Scenario.from_dict(doc))


@FUZZ
@given(near_valid)
def test_fuzz_nearly_valid_dicts_raise_only_scenario_errors(doc):
    only_scenario_errors(lambda: Scenario.from_dict(doc))


@FUZZ
@given(st.text(max_size=200) | st.binary(max_size=100))
def test_fuzz_random_text_raises_only_scenario_errors(text):
    only_scenario_errors(lambda: Scenario.from_toml(text))


@FUZZ
@given(st.sampled_from(BUILTINS), st.integers(0, 2000), st.integers(0, 20),
       st.text(alphabet=string.printable, max_size=12))
def test_fuzz_mutated_builtin_files_raise_only_scenario_errors(name, at, cut, insert):
    original = Scenario.builtin(name).to_toml()
    at %= len(original)
    text = original[:at] + insert + original[at + cut:]
    only_scenario_errors(lambda: Scenario.from_toml(text))


@FUZZ
@given(st.dictionaries(st.sampled_from(list(PARAMETERS)) | st.text(max_size=6), scalars,
                       max_size=4))
def test_fuzz_with_params_raises_only_scenario_errors(changes):
    only_scenario_errors(lambda: Scenario.builtin("demo").with_params(**changes))


names = st.from_regex(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,20}", fullmatch=True)
valid_scenarios = st.builds(
    lambda name, preset, agents, duration, g_ali, g_att, desc, events, intruder: Scenario.from_preset(
        preset, name=name, agents=agents, duration=duration, g_ali=g_ali, g_att=g_att,
        description=desc, schedule=[(t * duration, "g_ali", v) for t, v in events],
        intruder=intruder),
    names, st.sampled_from(list(PRESETS)), st.integers(2, 29),
    st.floats(0.5, 1e5), st.floats(0, 10), st.floats(0, 10),
    st.text().filter(lambda s: all(not 0xD800 <= ord(c) <= 0xDFFF for c in s)),
    st.lists(st.tuples(st.floats(0, 1), st.floats(0, 10)), max_size=5,
             unique_by=lambda e: e[0]),
    st.none() | st.builds(IntruderPlan, start=st.just(0.0),
                          attack_angles=st.lists(st.floats(-360, 360), min_size=1,
                                                 max_size=4).map(tuple),
                          approaches=st.integers(0, 10)),
)


@settings(max_examples=200, deadline=None)
@given(valid_scenarios)
def test_valid_scenarios_round_trip_exactly(s):
    assert Scenario.from_toml(s.to_toml()) == s
    assert Scenario.from_dict(s.to_dict()) == s
    data = json.loads(s.to_json())
    assert data["params"]["g_ali"] == s.params["g_ali"]
    assert [e["t"] for e in data["schedule"]] == sorted(e.t for e in s.schedule)
