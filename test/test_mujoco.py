"""MuJoCo beside PyBullet (docs/design.md, Physics engines): the same plant on both, and how closely they agree.

Tolerances (the figures measured on the shipped URDF are in docs/design.md):

- model queries (gravity, inverse dynamics, mass matrix) at random states against the nominal model:
  :data:`TOL_MODEL` relative (the same rigid bodies, the same math: rounding only);
- free response and PD + gravity with a 20 N, 0.1 s push on link 7 over 2 s, MuJoCo against PyBullet:
  every sample to :data:`TOL_RESPONSE` rad, and the peak deviation per joint to the issue's probe
  :data:`TOL_PEAK` rad (contacts off; with and without the preset's joint losses);
- a pick_and_place run of built-in controllers: tracking RMSE and torque total variation to :data:`TOL_RUN`
  relative;
- away from the joint limits only: at a limit the engines' limit models differ (the free fall's check).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco  # a regular dependency (pyproject.toml): missing, this file fails rather than skips
import numpy as np
import pytest
from test_engine_fast import run_both as run_fast_and_general

from panda_bench_analysis.bag import load_bag
from panda_bench_analysis.metrics import rmse, total_variation_rate
from panda_bench_controllers.base import Controller
from panda_bench_controllers.registry import CONTROLLERS
from panda_bench_sim.contract.config import ConfigError
from panda_bench_sim.contract.panda import Q_MAX, Q_MIN, QD_MAX, READY_POSE
from panda_bench_sim.contract.physics import physics_of
from panda_bench_sim.core import PandaModel, PandaPlant, load_preset
from panda_bench_tasks.cli import build_parser
from panda_bench_tasks.run_model import RunSpec, prepare
from panda_bench_tasks.runner import run_one

TOL_MODEL = 1e-9      # relative, model queries against the nominal model
TOL_RESPONSE = 1e-9   # rad, every sample of a 2 s response, MuJoCo against PyBullet
TOL_PEAK = 1e-4       # rad, the peak deviation of the PD + push response per joint (issue 27's probe)
TOL_RUN = 1e-6        # relative, tracking RMSE and torque TV of a pick_and_place run

KP = np.array([600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0])
KD = np.array([50.0, 50.0, 50.0, 20.0, 10.0, 5.0, 2.0])


@pytest.fixture(scope="module")
def gaz():
    return load_preset("gaz2019")


def lossless(preset):
    return dataclasses.replace(preset, friction_phi=None, joint_damping=np.zeros(7))


def relative(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / max(np.max(np.abs(b)), 1e-12))


def test_model_queries_are_the_nominal_models(gaz):
    """Gravity, inverse dynamics (with and without the preset's losses) and the mass matrix of the MuJoCo
    plant against the compiled nominal model, at random states inside the limits."""
    rng = np.random.default_rng(27)
    model = PandaModel(gaz)
    with PandaPlant(gaz, physics="mujoco") as plant:
        worst = {"gravity": 0.0, "rigid body": 0.0, "with losses": 0.0, "mass matrix": 0.0}
        for _ in range(50):
            q = rng.uniform(Q_MIN + 0.05, Q_MAX - 0.05)
            qd = rng.uniform(-QD_MAX, QD_MAX)
            qdd = rng.uniform(-10.0, 10.0, 7)
            worst["gravity"] = max(worst["gravity"], relative(plant.gravity(q), model.gravity(q)))
            worst["rigid body"] = max(worst["rigid body"], relative(plant.rigid_body_inverse_dynamics(q, qd, qdd),
                                                                    model.rigid_body_inverse_dynamics(q, qd, qdd)))
            worst["with losses"] = max(worst["with losses"], relative(plant.inverse_dynamics(q, qd, qdd),
                                                                      model.inverse_dynamics(q, qd, qdd)))
            worst["mass matrix"] = max(worst["mass matrix"], relative(plant.mass_matrix(q), model.mass_matrix(q)))
        for link in ("panda_link1", "panda_link7"):
            mass, moments = plant.link_dynamics(link)
            mass_b, moments_b = model.link_dynamics(link)
            assert mass == mass_b and np.allclose(np.sort(moments), np.sort(moments_b), rtol=TOL_MODEL)
    model.close()
    assert max(worst.values()) <= TOL_MODEL, worst


def response(physics: str, preset, law: str, push_link: str | None = "panda_link7", qd0=None, steps: int = 2000):
    """q after each of ``steps`` 1 ms steps from the ready pose: ``law`` pd (PD + the model's gravity), gc (the
    model's gravity only) or free (zero torque); a 20 N push along x on ``push_link`` from 0.5 s for 0.1 s."""
    model = PandaModel(preset)
    out = np.empty((steps, 7))
    with PandaPlant(preset, physics=physics) as plant:
        plant.reset(READY_POSE, qd0)
        for k in range(steps):
            q, qd, _ = plant.state()
            if law == "pd":
                tau = model.gravity(q) + KP * (READY_POSE - q) - KD * qd
            else:
                tau = model.gravity(q) if law == "gc" else np.zeros(7)
            plant.set_effort(tau)
            if push_link is not None and k == 500:
                plant.set_wrench(push_link, (20.0, 0.0, 0.0))
            if push_link is not None and k == 600:
                plant.clear_wrench()
            plant.step()
            out[k] = plant.state()[0]
    model.close()
    return out


@pytest.mark.parametrize("losses", [False, True], ids=["no losses", "gaz2019 losses"])
@pytest.mark.parametrize("link", ["panda_link7", "panda_link4", "panda_link8"])
def test_pd_push_response_agrees_with_pybullet(gaz, losses, link):
    preset = gaz if losses else lossless(gaz)
    a, b = response("pybullet", preset, "pd", link), response("mujoco", preset, "pd", link)
    peak_a, peak_b = np.abs(a - READY_POSE).max(axis=0), np.abs(b - READY_POSE).max(axis=0)
    assert peak_a.max() > 1e-3  # the push moved the arm
    assert np.abs(peak_a - peak_b).max() <= TOL_PEAK
    assert np.abs(a - b).max() <= TOL_RESPONSE


def test_free_response_agrees_with_pybullet(gaz):
    """Gravity-compensated free motion (0.3 rad/s on every joint at the start) over 2 s, no losses."""
    preset = lossless(gaz)
    qd0 = np.full(7, 0.3)
    a, b = response("pybullet", preset, "gc", None, qd0), response("mujoco", preset, "gc", None, qd0)
    assert np.abs(a - READY_POSE).max() > 0.3  # it moved
    assert np.abs(a - b).max() <= TOL_RESPONSE


def test_the_free_fall_agrees_until_a_joint_limit(gaz):
    """Zero torque: the arm falls into a joint limit within 0.25 s; the engines agree up to it, and differ at it
    (PyBullet's limit constraint against MuJoCo's soft one: docs/design.md, Physics engines)."""
    preset = lossless(gaz)
    a, b = response("pybullet", preset, "free", None, steps=400), response("mujoco", preset, "free", None, steps=400)
    at_limit = np.flatnonzero(((a < Q_MIN + 1e-3) | (a > Q_MAX - 1e-3)).any(axis=1))
    assert 0 < at_limit[0] < 300
    assert np.abs(a[:at_limit[0]] - b[:at_limit[0]]).max() <= TOL_RESPONSE
    assert np.abs(a - b).max() > TOL_PEAK  # past it, they part


def run(tmp_path, controller: str, physics: str | None, scenario: str = "ideal", duration: float = 6.0,
        name: str | None = None, sub: str = ""):
    spec = RunSpec(controller, "pick_and_place", out=tmp_path / (sub or (physics or "pybullet")), engine="inprocess",
                   quiet=True, physics=physics, scenario=scenario, seed=5, duration=duration, name=name)
    result = run_one(spec)
    assert result.status == "completed", result.reason
    return result


@pytest.mark.parametrize("controller, scenario", [("computed_torque_controller", "ideal"),
                                                  ("joint_position_controller", "ideal"), ("aic", "ideal"),
                                                  ("joint_impedance_controller", "realistic_pushes")])
def test_pick_and_place_runs_agree(tmp_path, controller, scenario):
    """The whole in-process run on both engines, both on the compiled tick: the same tracking RMSE and torque
    TV."""
    on_bullet, on_mujoco = run(tmp_path, controller, None, scenario), run(tmp_path, controller, "mujoco", scenario)
    assert on_bullet.compiled_ticks > 0 and on_mujoco.compiled_ticks > 0
    a, b = load_bag(on_bullet.bag), load_bag(on_mujoco.bag)
    assert physics_of(a.config) == "pybullet" and "physics" not in a.config
    assert b.config["physics"] == {"name": "mujoco", "version": mujoco.__version__}
    assert a.t.size == b.t.size == 6000  # the hold and the first move
    for r in (a, b):
        r.rmse = rmse(r.q - r.reference.sample_many(r.t)[0])
        r.tv = total_variation_rate(r.t, r.tau)
    assert a.rmse.max() > 0 and a.tv.max() > 0
    assert relative(b.rmse, a.rmse) <= TOL_RUN
    assert relative(b.tv, a.tv) <= TOL_RUN


def test_two_mujoco_runs_write_the_same_bag(tmp_path):
    first = run(tmp_path, "mrac", "mujoco", "realistic_pushes", 2.0, name="same", sub="one")
    second = run(tmp_path, "mrac", "mujoco", "realistic_pushes", 2.0, name="same", sub="two")
    files = sorted(p.name for p in Path(first.bag).iterdir())
    assert files == sorted(p.name for p in Path(second.bag).iterdir())
    for name in files:
        assert (Path(first.bag) / name).read_bytes() == (Path(second.bag) / name).read_bytes(), name


def test_physics_choice_and_its_errors(tmp_path, gaz):
    config = prepare(RunSpec("aic", "pick_and_place", out=tmp_path, physics="mujoco"))
    assert config["physics"] == {"name": "mujoco", "version": mujoco.__version__}
    assert "physics" not in prepare(RunSpec("aic", "pick_and_place", out=tmp_path))  # PyBullet: as before
    assert RunSpec("aic", "pick_and_place", physics="mujoco").run_name == "aic-pick_and_place-mujoco"
    with pytest.raises(ConfigError, match="--physics: .*expected one of pybullet, mujoco, got 'ode'"):
        prepare(RunSpec("aic", "pick_and_place", out=tmp_path, physics="ode"))
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--controller", "aic", "--task", "pick_and_place", "--physics", "ode"])
    assert build_parser().parse_args(["study", "paper", "--out", "x", "--physics", "mujoco"]).physics == "mujoco"
    assert build_parser().parse_args(["tune", "--controller", "aic", "--objective", "o", "--trials", "1", "--out",
                                      "x", "--physics", "mujoco"]).physics == "mujoco"
    # a plant preset names its engine
    preset = tmp_path / "on_mujoco.yaml"
    preset.write_text(f"urdf: {gaz.urdf_path}\nphysics: mujoco\n")
    assert load_preset(str(preset)).physics == "mujoco"
    assert prepare(RunSpec("aic", "pick_and_place", plant=str(preset), out=tmp_path))["physics"]["name"] == "mujoco"
    with PandaPlant(load_preset(str(preset))) as plant:
        assert plant.physics == "mujoco" and plant.compiles_ticks() and plant.mujoco_ids is not None
    preset.write_text(f"urdf: {gaz.urdf_path}\nphysics: gazebo\n")
    with pytest.raises(ConfigError, match=r"on_mujoco.yaml: physics: expected one of pybullet, mujoco"):
        load_preset(str(preset))


def test_limits_and_divergence_as_on_pybullet(gaz):
    with PandaPlant(gaz, physics="mujoco") as plant, PandaPlant(gaz) as bullet:
        assert np.array_equal(plant.tau_limit, bullet.tau_limit)
        assert np.array_equal(plant.q_lower, bullet.q_lower) and np.array_equal(plant.q_upper, bullet.q_upper)
        assert plant.link_names == bullet.link_names
        applied = plant.set_effort(np.full(7, 1000.0))
        assert np.array_equal(applied, plant.tau_limit)
        with pytest.raises(KeyError, match="unknown link 'tool'"):
            plant.set_wrench("tool", (1.0, 0.0, 0.0))
        plant.reset(READY_POSE, np.full(7, 100.0))  # far beyond 25 q̇_max: the first step fails, naming the joint
        with pytest.raises(Exception, match="simulation diverged at physics step 1 .*panda_joint1"):
            plant.step()


@pytest.mark.parametrize("controller, scenario", [(c, "ideal") for c in CONTROLLERS] + [
    ("aic", "realistic"), ("mrac", "realistic_pushes"), ("computed_torque_controller", "delay")])
def test_mujoco_compiled_ticks_write_the_general_loops_bag(tmp_path, monkeypatch, controller, scenario):
    """The compiled tick between MuJoCo's state read and mj_step is the general loop's MuJoCo plant, bit for
    bit: every message of the bag, with segments ending at blocks, pushes and the scenario's noise blocks."""
    runs = run_fast_and_general(tmp_path, monkeypatch, controller, block=333, scenario=scenario, physics="mujoco")
    (fast, fast_msgs), (general, general_msgs) = runs["fast"], runs["general"]
    compiled = CONTROLLERS[controller].compiled_law is not Controller.compiled_law
    assert bool(runs["fast_segments"]) == compiled and (fast.compiled_ticks > 0) == compiled
    assert general.compiled_ticks == 0 and fast.status == general.status == "completed"
    assert fast_msgs.keys() == general_msgs.keys()
    for topic in fast_msgs:
        assert fast_msgs[topic] == general_msgs[topic], topic
