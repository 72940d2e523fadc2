"""Physics: hover equilibrium, the gyroscopic term's sign, integrator accuracy."""

from __future__ import annotations

import math

import pytest

from companion.model.vehicle import load_profile
from sitl.offline import run
from sitl.physics import PhysicsParams, derivatives, make_stepper
from sitl.scenario import Rates, Scenario
from sitl.sim import Simulator
from sitl.trajectory import TrajectoryConfig

PROFILE = load_profile("pelican")
PP = PhysicsParams.from_profile(PROFILE)


def test_hover_omega_sq_is_mg_over_4b() -> None:
    w2 = PROFILE.hover_omega_sq_rad2_s2
    assert w2 == pytest.approx(PROFILE.mass_kg * PROFILE.gravity_m_s2 / (4 * PROFILE.thrust_coeff_n_s2))
    xdot = derivatives(0.0, [0.0, 0.0, 10.0] + [0.0] * 9, [w2] * 4, (0.0,) * 4, PP)
    assert max(abs(v) for v in xdot) < 1e-12


def test_sim_holds_still_in_hover() -> None:
    sim = Simulator(Scenario(vehicle=PROFILE, duration_s=5.0))
    for _ in range(3000):
        sim.step()
    s = sim.state
    assert max(abs(s.pos_m[0]), abs(s.pos_m[1]), abs(s.pos_m[2] - 10.0)) < 1e-9
    assert max(abs(a) for a in s.euler_rad) < 1e-9
    assert not sim.pop_events()


def test_gyroscopic_torque_sign() -> None:
    """τ_gyro = -ω × (J_T Ω e_z) = (-J_T q Ω, +J_T p Ω, 0) (eq. 1 printed -J_T p Ω on both)."""
    w2 = PROFILE.hover_omega_sq_rad2_s2
    # rotors 2 and 4 (ccw, spin +1) faster: Ω > 0; no net torque from U at these speeds? set yaw aside
    omega_sq = [w2, w2 * 1.2, w2, w2 * 1.2]
    big_omega = sum(r.spin * math.sqrt(w) for r, w in zip(PROFILE.rotors_by_number, omega_sq, strict=True))
    assert big_omega > 0
    base = [0.0, 0.0, 10.0] + [0.0] * 9
    p_state = list(base)
    p_state[9] = 1.0  # p = 1 rad/s
    q_state = list(base)
    q_state[10] = 1.0
    d0 = derivatives(0.0, base, omega_sq, (0.0,) * 4, PP)
    dp = derivatives(0.0, p_state, omega_sq, (0.0,) * 4, PP)
    dq = derivatives(0.0, q_state, omega_sq, (0.0,) * 4, PP)
    jt = PROFILE.rotor_inertia_kg_m2
    jx, jy, _ = PROFILE.inertia_kg_m2
    kq = PROFILE.angular_drag_n_m_s[1]
    kp = PROFILE.angular_drag_n_m_s[0]
    assert dp[10] - d0[10] == pytest.approx(jt * big_omega / jy)   # q̇ gains +J_T p Ω / J_y
    assert dq[9] - d0[9] == pytest.approx(-jt * big_omega / jx)    # ṗ gains -J_T q Ω / J_x
    assert dp[9] - d0[9] == pytest.approx(-kp / jx)
    assert dq[10] - d0[10] == pytest.approx(-kq / jy)


def test_exact_euler_kinematics() -> None:
    """ψ̇ = (q sin φ + r cos φ)/cos θ, not r (the hover approximation)."""
    s = [0.0, 0.0, 10.0, 0.0, 0.0, 0.0, 0.3, 0.4, 0.0, 0.0, 0.2, 0.5]
    d = derivatives(0.0, s, [PROFILE.hover_omega_sq_rad2_s2] * 4, (0.0,) * 4, PP)
    assert d[8] == pytest.approx((0.2 * math.sin(0.3) + 0.5 * math.cos(0.3)) / math.cos(0.4))
    assert d[7] == pytest.approx(0.2 * math.cos(0.3) - 0.5 * math.sin(0.3))


def test_fast_stepper_matches_generic_rk4() -> None:
    from sitl.physics import rk4_step

    s = [0.1, -0.2, 5.0, 0.3, -0.1, 0.2, 0.1, -0.2, 0.3, 0.5, -0.4, 0.2]
    a = rk4_step(s, 0.001, 10.5, 0.01, -0.02, 0.003, 40.0, PP)
    b = make_stepper(PP, 0.001, "rk4")(s, 10.5, 0.01, -0.02, 0.003, 40.0)
    assert max(abs(x - y) for x, y in zip(a, b, strict=True)) < 1e-12


def test_compiled_step_matches_reference_at_large_angle_steps() -> None:
    """Rates of ~40 rad/s over 10 ms move the stage angles past the small-angle series of
    ``sincos_shift`` (|δ| ≥ 0.02 rad), so its exact sin/cos branch is exercised too."""
    from sitl.physics import rk4_step

    s = [0.1, -0.2, 5.0, 0.3, -0.1, 0.2, 0.4, -0.3, 1.0, 40.0, -35.0, 30.0]
    a = rk4_step(s, 0.01, 12.0, 0.1, -0.2, 0.03, 400.0, PP)
    b = make_stepper(PP, 0.01, "rk4")(s, 12.0, 0.1, -0.2, 0.03, 400.0)
    assert max(abs(x - y) for x, y in zip(a, b, strict=True)) < 1e-12


def test_compiled_rk2_is_the_midpoint_rule() -> None:
    from sitl.physics import body_rates

    s = [0.1, -0.2, 5.0, 0.3, -0.1, 0.2, 0.1, -0.2, 0.3, 0.5, -0.4, 0.2]
    dt = 0.002
    k1 = body_rates(s, 10.5, 0.01, -0.02, 0.003, 40.0, PP)
    mid = [x + 0.5 * dt * k for x, k in zip(s, k1, strict=True)]
    k2 = body_rates(mid, 10.5, 0.01, -0.02, 0.003, 40.0, PP)
    a = [x + dt * k for x, k in zip(s, k2, strict=True)]
    b = make_stepper(PP, dt, "rk2")(s, 10.5, 0.01, -0.02, 0.003, 40.0)
    assert max(abs(x - y) for x, y in zip(a, b, strict=True)) < 1e-12


def test_plain_python_fallback_flies_the_same() -> None:
    """NUMBA_DISABLE_JIT=1 runs the compiled plant step as the Python it is written in (the path
    without numba): the same 20 s of a faulted rectangle, state within 1e-9 at the end."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    code = ("import json; from sitl.offline import run; from sitl.scenario import load_scenario\n"
            "sc = load_scenario('rectangle_serious').replace(duration_s=20.0)\n"
            "from sitl.faults import Fault\n"
            "f = Fault(target='rotor', kind='loe', rotor=2, amplitude=0.2, start_s=5.0)\n"
            "sc = sc.replace(faults=(f,))\n"
            "tr = run(sc); print(json.dumps(tr.state[-1].tolist()))\n")
    out = {}
    for jit in ("0", "1"):
        env = dict(os.environ, NUMBA_DISABLE_JIT=jit, PYTHONPATH=str(repo))
        res = subprocess.run([sys.executable, "-c", code], env=env, cwd=repo, capture_output=True,
                             text=True, check=True, timeout=300)
        out[jit] = json.loads(res.stdout.strip().splitlines()[-1])
    assert max(abs(a - b) for a, b in zip(out["0"], out["1"], strict=True)) < 1e-9
    assert out["0"][2] > 5.0  # it flew (a crashed run would agree trivially)


def test_rk2_close_to_rk4_at_1khz() -> None:
    """The cheaper RK2 option stays within 1 mm of RK4 over 40 s of the rectangle."""
    traj = TrajectoryConfig(kind="rectangle", duration_s=40.0, hold_s=5.0, side_m=5.0)
    a = run(Scenario(vehicle=PROFILE, duration_s=40.0, trajectory=traj, rates=Rates(integrator="rk4")))
    b = run(Scenario(vehicle=PROFILE, duration_s=40.0, trajectory=traj, rates=Rates(integrator="rk2")))
    assert abs(a.pos_m - b.pos_m).max() < 1e-3


def test_kernel_cache_follows_every_kernel_source(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """numba's own cache misses edits of functions compiled in from other files (batch's kernel
    runs physics' and faults' code): the kernels' cache directory is keyed by all kernel sources,
    so an edit of sitl/faults.py alone gives a fresh cache; import removes nothing, and the
    explicit compile step's prune removes the stale one."""
    import os
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    for pkg in ("sitl", "companion"):
        shutil.copytree(repo / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    env = dict(os.environ, PYTHONPATH=str(tmp_path))

    def run(code: str) -> str:
        out = subprocess.run([sys.executable, "-c", code], env=env, cwd=tmp_path, capture_output=True,
                             text=True, check=True, timeout=60)
        return out.stdout.strip()

    def cache_dir() -> Path:
        return Path(run("from companion.model.jit import CACHE_DIR; print(CACHE_DIR)"))

    first = cache_dir()
    assert first.parent == tmp_path / "companion" / "model" / "__pycache__"
    assert first.name.startswith("numba-")
    first.mkdir(parents=True, exist_ok=True)
    assert cache_dir() == first  # unchanged sources: the same cache
    with open(tmp_path / "sitl" / "faults.py", "a") as fh:
        fh.write("\n# an edit\n")
    second = cache_dir()
    assert second != first and first.exists()  # importing deletes nothing
    run("from companion.model.jit import prune_stale_caches; prune_stale_caches()")
    assert not first.exists()
