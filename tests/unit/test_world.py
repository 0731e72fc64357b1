"""The world file: one reader, the scenario's checks, one line per bad case; the true tasks it draws."""

from __future__ import annotations

import numpy as np
import pytest

from planner.errors import InputError
from planner.scenario import Scenario

from mecflight.dispatch import tasks_from_plan
from mecflight.planning import plan as plan_mission
from mecflight.world import Blackout, UavLoss, World, load_world, true_instance, world_from_dict

GOOD = """
[tasks]
knowledge = "online"
seed = 7

[channel]
fading = false

[[uav_loss]]
uav = 1
at_s = 15

[[blackout]]
uav = 0
from_s = 10.0
duration_s = 4.0
"""


@pytest.fixture(scope="module")
def plan():
    return plan_mission(Scenario().replace(time={"horizon_s": 40.0, "n_slots": 20}, users={"task_probability": 0.5}),
                        "local", 0)


def test_a_good_file_reads_and_round_trips(tmp_path):
    path = tmp_path / "w.toml"
    path.write_text(GOOD)
    world = load_world(path)
    assert world.online and world.tasks.seed == 7 and world.source == str(path)
    assert world.channel.fading is False and world.channel.shadowing is True and world.channel.seed is None
    assert world.uav_loss == (UavLoss(uav=1, at_s=15.0),)
    assert world.blackout == (Blackout(uav=0, from_s=10.0, duration_s=4.0),)
    assert world.blackouts_of(0) == ((10.0, 4.0),) and world.blackouts_of(1) == ()
    assert world_from_dict(world.to_dict(), source=str(path)) == world
    assert World() == world_from_dict({}) and not World().online and not World().has_link_faults


@pytest.mark.parametrize("text, line", [
    ("[tasks]\nknowledge = 'psychic'\n", "w.toml: tasks.knowledge: must be one of clairvoyant, online, got 'psychic'"),
    ("[tasks]\nseed = 'x'\n", "w.toml: tasks.seed: expected an integer, got str 'x'"),
    ("[tasks]\nseed = -1\n", "w.toml: tasks.seed: must be >= 0, got -1"),
    ("[tasks]\nsead = 1\n", "w.toml: tasks.sead: unknown key (known: knowledge, seed)"),
    ("[weather]\n", "w.toml: weather: unknown section (known: tasks, channel, wind, turbulence, gps, uav_loss, blackout, gust, gps_glitch, gps_dropout)"),
    ("[channel]\nfading = 1\n", "w.toml: channel.fading: expected true or false, got 1"),
    ("[[uav_loss]]\nuav = 1\n", "w.toml: uav_loss[0].at_s: missing (each entry needs uav, at_s)"),
    ("[uav_loss]\nuav = 1\nat_s = 2\n", "w.toml: uav_loss: expected an array of tables ([[uav_loss]])"),
    ("[[blackout]]\nuav = 0\nfrom_s = 1\nduration_s = 0\n", "w.toml: blackout[0].duration_s: must be > 0, got 0"),
    ("[[blackout]]\nuav = 0.5\nfrom_s = 1\nduration_s = 1\n", "w.toml: blackout[0].uav: expected an integer, got float 0.5"),
    ("[tasks\n", "w.toml: invalid TOML"),
])
def test_each_bad_file_is_one_line(tmp_path, text, line):
    (tmp_path / "w.toml").write_text(text)
    with pytest.raises(InputError) as info:
        load_world(tmp_path / "w.toml")
    message = str(info.value).replace(str(tmp_path) + "/", "")
    assert message.startswith(line) and "\n" not in message


WEATHER = """
[wind]
speed_m_s = 8.0
from_deg = 270
[turbulence]
intensity = "moderate"
seed = 3
[[gust]]
at_s = 20
peak_m_s = 12
duration_s = 4
[gps]
noise_m = 0.5
bias_m = 1.0
bias_tau_s = 30
seed = 4
[[gps_glitch]]
uav = 1
at_s = 25
offset_m = 20
toward_deg = 90
[[gps_dropout]]
uav = 0
from_s = 30
duration_s = 5
"""


def test_weather_and_sensors_read_into_the_sitl_configs(tmp_path):
    (tmp_path / "w.toml").write_text(WEATHER)
    world = load_world(tmp_path / "w.toml")
    assert world.has_weather and world_from_dict(world.to_dict(), source=world.source) == world
    air = world.weather_config()
    assert (air.wind_speed_m_s, air.wind_from_deg, air.turbulence) == (8.0, 270.0, "moderate")
    assert air.gusts[0].peak_m_s == 12.0 and air.gusts[0].from_deg == 0.0
    gps0, gps1 = world.gps_config(0), world.gps_config(1)
    assert gps0.dropouts[0].from_s == 30.0 and not gps0.glitches
    assert gps1.glitches[0].offset_ned_m == pytest.approx((0.0, 20.0)) and gps1.glitches[0].duration_s == float("inf")
    assert (gps1.noise_m, gps1.bias_m, gps1.bias_tau_s) == (0.5, 1.0, 30.0)
    assert not World().has_weather and world_from_dict({"wind": {"speed_m_s": 0}}).weather_config() is None


@pytest.mark.parametrize("text, line", [
    ('[turbulence]\nintensity = "stormy"\n', "w.toml: turbulence.intensity: must be one of none, light, moderate, "
     "severe, got 'stormy'"),
    ("[wind]\nspeed_m_s = -1\n", "w.toml: wind.speed_m_s: must be >= 0, got -1"),
    ("[wind]\nfrom_deg = 360\n", "w.toml: wind.from_deg: must be < 360, got 360"),
    ("[wind]\nknots = 3\n", "w.toml: wind.knots: unknown key"),
    ("[gps]\nbias_tau_s = 0\n", "w.toml: gps.bias_tau_s: must be > 0, got 0"),
    ("[wind]\nspeed_m_s = 800.0\n", "w.toml: wind.speed_m_s: must be <= 30, got 800"),
    ("[wind]\nup_m_s = -20.0\n", "w.toml: wind.up_m_s: must be >= -10, got -20"),
    ("[turbulence]\nsigma_m_s = 11.0\n", "w.toml: turbulence.sigma_m_s: must be <= 10, got 11"),
    ("[[gust]]\nat_s = 1\npeak_m_s = 1e6\nduration_s = 3\n", "w.toml: gust[0].peak_m_s: must be <= 30, got 1e+06"),
    ("[gps]\nnoise_m = 1e6\n", "w.toml: gps.noise_m: must be <= 100, got 1e+06"),
    ("[gps]\nvelocity_noise_m_s = 20.0\n", "w.toml: gps.velocity_noise_m_s: must be <= 10, got 20"),
    ("[[gps_glitch]]\nuav = 0\nat_s = 1\noffset_m = 1e9\n",
     "w.toml: gps_glitch[0].offset_m: must be <= 10000, got 1e+09"),
    ("[[gust]]\nat_s = 1\npeak_m_s = 3\n", "w.toml: gust[0].duration_s: missing"),
    ("[[gps_glitch]]\nuav = 0\nat_s = 1\n", "w.toml: gps_glitch[0].offset_m: missing"),
])
def test_bad_weather_is_one_line(tmp_path, text, line):
    (tmp_path / "w.toml").write_text(text)
    with pytest.raises(InputError) as info:
        load_world(tmp_path / "w.toml")
    message = str(info.value).replace(str(tmp_path) + "/", "")
    assert message.startswith(line) and "\n" not in message


def test_a_missing_file_is_one_line(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        load_world(tmp_path / "nope.toml")


@pytest.mark.parametrize("data, line", [
    ({"uav_loss": [{"uav": 2, "at_s": 5}]}, "w.toml: uav_loss[0].uav: UAV 2 does not exist: the plan has 2 (0-1)"),
    ({"uav_loss": [{"uav": 0, "at_s": 40}]}, "w.toml: uav_loss[0].at_s: 40 s is past the mission (horizon_s 40 s)"),
    ({"uav_loss": [{"uav": 0, "at_s": 5}, {"uav": 0, "at_s": 9}]},
     "w.toml: uav_loss[1].uav: UAV 0 is already lost by an earlier uav_loss"),
    ({"blackout": [{"uav": 3, "from_s": 1, "duration_s": 1}]}, "w.toml: blackout[0].uav: UAV 3 does not exist"),
    ({"blackout": [{"uav": 1, "from_s": 38, "duration_s": 3}]},
     "w.toml: blackout[0]: 38 s + 3 s ends past the mission (horizon_s 40 s)"),
    ({"gps_glitch": [{"uav": 2, "at_s": 5, "offset_m": 3}]}, "w.toml: gps_glitch[0].uav: UAV 2 does not exist"),
    ({"gps_dropout": [{"uav": 0, "from_s": 41, "duration_s": 1}]},
     "w.toml: gps_dropout[0].from_s: 41 s is past the mission (horizon_s 40 s)"),
    ({"gust": [{"at_s": 40, "peak_m_s": 5, "duration_s": 1}]}, "w.toml: gust[0].at_s: 40 s is past the mission"),
])
def test_faults_are_checked_against_the_plan(plan, data, line):
    world = world_from_dict(data, source="w.toml")
    with pytest.raises(InputError) as info:
        world.check(plan)
    assert str(info.value).startswith(line)


def test_online_tasks_differ_from_the_plan_and_follow_the_world_seed(plan):
    clairvoyant = true_instance(plan, World())
    assert clairvoyant is plan.instance
    online = true_instance(plan, world_from_dict({"tasks": {"knowledge": "online", "seed": 7}}))
    again = true_instance(plan, world_from_dict({"tasks": {"knowledge": "online", "seed": 7}}))
    other = true_instance(plan, world_from_dict({"tasks": {"knowledge": "online", "seed": 8}}))
    assert online == again and online != other
    assert not np.array_equal(online.task_bits, plan.instance.task_bits)
    assert not np.array_equal(online.deadline_s, plan.instance.deadline_s)
    np.testing.assert_array_equal(online.user_pos_m, plan.instance.user_pos_m)  # users stand where the planner knew
    s = plan.scenario.users
    bits = online.task_bits[online.task_bits > 0]
    assert bits.min() >= s.task_bits_min and bits.max() <= s.task_bits_max
    assert 0.3 < (online.task_bits > 0).mean() < 0.7  # task_probability 0.5
    # The world's seed equal to the plan's gives the plan's own tasks: the draw is generate_instance's.
    same = true_instance(plan, world_from_dict({"tasks": {"knowledge": "online", "seed": plan.instance.seed}}))
    np.testing.assert_array_equal(same.task_bits, plan.instance.task_bits)


def test_true_tasks_take_the_plans_route_or_run_unforeseen_on_their_device(plan):
    online = true_instance(plan, world_from_dict({"tasks": {"knowledge": "online", "seed": 7}}))
    tasks = tasks_from_plan(plan, online)
    assert len(tasks) == int((online.task_bits > 0).sum())
    planned = {(t.slot, t.user): t for t in tasks_from_plan(plan)}
    unforeseen = [t for t in tasks if not t.foreseen]
    assert unforeseen and len(unforeseen) < len(tasks)
    for t in tasks:
        assert t.bits == online.task_bits[t.slot, t.user] and t.deadline_s == online.deadline_s[t.user]
        if t.foreseen:
            p = planned[(t.slot, t.user)]
            assert (t.planned_uav, t.planned_cpu_hz, t.planned_delay_s) == (p.planned_uav, p.planned_cpu_hz,
                                                                           p.planned_delay_s)
        else:
            assert (t.slot, t.user) not in planned and t.planned_uav is None and np.isnan(t.planned_delay_s)


def test_a_calm_world_leaves_the_sitl_the_ideal_point_mass():
    """Zero wind, no turbulence, perfect GPS: the vehicles' configs are the ones without a world, so the flight
    is today's to the bit (tests/integration/test_fly_world.py holds a clairvoyant world's jobs.csv byte-equal)."""
    from mecflight.world import world_configs
    from sitl import default_configs

    configs = default_configs(2)
    calm = world_from_dict({"wind": {"speed_m_s": 0.0, "from_deg": 90.0}, "turbulence": {"intensity": "none"},
                            "gps": {"noise_m": 0.0, "seed": 9}})
    assert not calm.has_weather and world_configs(configs, calm) == configs
    breeze = world_from_dict({"wind": {"speed_m_s": 3.0}})
    aired = world_configs(configs, breeze)
    assert all(c.weather is not None and c.gps is None for c in aired)
