"""Worked example (docs/your_system.md): Gymnasium's MuJoCo Reacher-v5 as the real system, a
2-link planar arm written in CasADi from textbook rigid-body equations as the nominal model.

State seen by the learner (n = 8): x = [q0, q1, q̇0, q̇1, tip_x, tip_y, a0_prev, a1_prev] —
joint angles [rad], joint rates [10 rad/s], the fingertip position [dm] in the arm's plane
(world x, y) and the last applied action (clamped to [−1, 1], MuJoCo's data.ctrl); the units
are ``SCALES`` (``Scales()`` is plain SI). The fingertip and
the action are part of the state so that the task's cost (x − x_ref)ᵀQ(x − x_ref) can weigh
what Gymnasium's reward weighs, the distance to the target and |a|²: a reference is
[0, 0, 0, 0, target_x, target_y, 0, 0]. Input (m = 2): u, the applied action is a = 0.3·u
(Gymnasium clips it to [−1, 1]; the model clamps it the same way).

Nominal model (what a user writes from the XML's geometry and a textbook): two uniform rods
(lengths 0.1 and 0.11 m, masses from the geoms' density), the fingertip's point mass, joint
torque τ = gear·a, M(q) q̈ + c(q, q̇) = τ − damping·q̇, integrated with RK4 at the env's
0.01 s, two substeps per control step (0.02 s). MuJoCo's model has joint damping
1 N·m·s/rad, a rotor inertia ("armature") of 1 kg·m² per joint, gear 200 and a joint limit of
±3 rad on the elbow. The example's default nominal model has no damping, no joint limit and
an inexact gear (180); it keeps the rotor inertia, because without it the model is not a
model of this arm at all: the links' own inertia (~1e-4 kg·m²) is 10⁴ times smaller, and the
one-step prediction of the literal no-armature model along a measured episode grows to
~1e159 (measured; `nominal_model(gear=200, armature=0)`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import hygipo

L0, L1 = 0.1, 0.11            # link lengths [m]: joint0 → joint1, joint1 → fingertip
ROD_MASS = 0.0356             # each link's mass [kg] (capsule geoms, density 1000)
TIP_MASS = 0.0042             # fingertip sphere [kg]
DT_SIM, SUBSTEPS = 0.01, 2    # env timestep and frame skip: one control step is 0.02 s
HORIZON = 50                  # Reacher-v5 episode length
TARGET_RADIUS = 0.2           # Gymnasium samples targets uniformly in the disc |g| < 0.2


def arm_dynamics(cs, gear: float, armature: float, damping: float, scales=None):
    """CasADi Function (x, u) → x_next of the nominal arm (see module doc), in the learner's
    scaled coordinates (default ``SCALES``; ``Scales()`` is SI with u = a)."""
    sc = scales or SCALES
    x, u = cs.SX.sym("x", 8), cs.SX.sym("u", 2)
    a_c = cs.fmin(cs.fmax(sc.action * u, -1.0), 1.0)

    def accel(q, qd):
        # Rod k: mass m, COM at l/2, I_c = m l²/12; the tip mass sits at the end of link 1.
        m0, m1, mt = ROD_MASS, ROD_MASS, TIP_MASS
        I0, I1 = m0 * L0**2 / 12, m1 * L0**2 / 12
        c1 = cs.cos(q[1])
        s1 = cs.sin(q[1])
        # Link 1 with the tip: mass m1 + mt, first moment about joint1 m1·L0/2 + mt·L1,
        # inertia about joint1 I1 + m1 (L0/2)² + mt L1² (link 1's rod is 0.1 m long, the tip at 0.11).
        M1 = m1 + mt
        S1 = m1 * L0 / 2 + mt * L1
        J1 = I1 + m1 * (L0 / 2) ** 2 + mt * L1**2
        J0 = I0 + m0 * (L0 / 2) ** 2
        M11 = J0 + J1 + M1 * L0**2 + 2 * S1 * L0 * c1 + armature
        M12 = J1 + S1 * L0 * c1
        M22 = J1 + armature
        h = S1 * L0 * s1
        tau = gear * a_c - damping * qd
        rhs0 = tau[0] + h * (2 * qd[0] * qd[1] + qd[1] ** 2)
        rhs1 = tau[1] - h * qd[0] ** 2
        det = M11 * M22 - M12 * M12
        return cs.vertcat((M22 * rhs0 - M12 * rhs1) / det, (M11 * rhs1 - M12 * rhs0) / det)

    def f(z):  # z = [q, q̇]
        return cs.vertcat(z[2:4], accel(z[0:2], z[2:4]))

    z = cs.vertcat(x[0:2], sc.rate * x[2:4])
    for _ in range(SUBSTEPS):
        k1 = f(z)
        k2 = f(z + DT_SIM / 2 * k1)
        k3 = f(z + DT_SIM / 2 * k2)
        k4 = f(z + DT_SIM * k3)
        z = z + DT_SIM / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    tip = cs.vertcat(L0 * cs.cos(z[0]) + L1 * cs.cos(z[0] + z[1]),
                     L0 * cs.sin(z[0]) + L1 * cs.sin(z[0] + z[1]))
    return cs.Function("reacher_arm", [x, u], [cs.vertcat(z[0:2], z[2:4] / sc.rate, sc.tip * tip, a_c)])


@dataclass(frozen=True)
class Scales:
    """Units of the learner's state and input: x = [q, q̇/rate, tip·tip_scale, a_prev] and the
    applied action a = clamp(action·u). The policy sees these numbers (the MLP has no input
    normalization), the cost weighs them, the trust region bounds θ in them."""
    tip: float = 1.0      # fingertip and target coordinates multiplied by this
    rate: float = 1.0     # joint rates divided by this
    action: float = 1.0   # a = action · u


# The example's coordinates (docs/reacher_hygipo.md): fingertip and target in decimetres, joint
# rates in units of 10 rad/s, so that every network input is O(1) (the MLP has no input
# normalization: in metres the target is ~0.1 and hardly moves the first layer, rates of tens
# of rad/s saturate it); a = 0.3·u, so that the initial network's outputs O(1) are moderate
# torques (gear 200 and armature 1 give q̈ ≈ 200 rad/s² at |a| = 1).
SCALES = Scales(tip=10.0, rate=10.0, action=0.3)


def nominal_model(gear: float = 180.0, armature: float = 1.0, damping: float = 0.0, build_dir=None,
                  scales: "Scales | None" = None):
    import casadi as cs
    return hygipo.casadi_model(arm_dynamics(cs, gear, armature, damping, scales), name="reacher_arm",
                               build_dir=build_dir)


def arm_state(env, scales=None) -> np.ndarray:
    """The learner's state from MuJoCo's data (qpos[0:2], qvel[0:2], fingertip x, y, ctrl)."""
    sc = scales or SCALES
    d = env.unwrapped.data
    tip = env.unwrapped.get_body_com("fingertip")
    a = np.clip(d.ctrl[0:2], -1.0, 1.0)
    return np.array([d.qpos[0], d.qpos[1], d.qvel[0] / sc.rate, d.qvel[1] / sc.rate,
                     sc.tip * tip[0], sc.tip * tip[1], a[0], a[1]])


def reset_to_target(env, x0, ref, seed, scales=None):
    """Gymnasium's own reset (random joint start, small random rates), then the target from ref."""
    sc = scales or SCALES
    env.reset(seed=seed)
    u = env.unwrapped
    qpos, qvel = u.data.qpos.copy(), u.data.qvel.copy()
    qpos[2:4] = np.asarray(ref[4:6]) / sc.tip
    qvel[2:4] = 0.0
    u.set_state(qpos, qvel)
    u.data.ctrl[:] = 0.0


def target(seed: int) -> np.ndarray:
    """A target g uniform in the disc of radius 0.2 (as Gymnasium) [m]."""
    rng = np.random.default_rng(seed)
    while True:
        g = rng.uniform(-TARGET_RADIUS, TARGET_RADIUS, 2)
        if np.linalg.norm(g) < TARGET_RADIUS:
            return g


def sample_target(seed: int, scales=None) -> np.ndarray:
    """A reference [0, 0, 0, 0, g_x, g_y, 0, 0] (scaled) with g = target(seed)."""
    g = (scales or SCALES).tip * target(seed)
    return np.array([0.0, 0.0, 0.0, 0.0, g[0], g[1], 0.0, 0.0])


def reacher_system(scales=None):
    import gymnasium as gym
    sc = scales or SCALES
    env = gym.make("Reacher-v5")
    return hygipo.GymnasiumSystem(env, lambda e: arm_state(e, sc), 8, 2,
                                  reset=lambda e, x0, ref, seed: reset_to_target(e, x0, ref, seed, sc),
                                  to_action=lambda u: sc.action * np.asarray(u))


def target_spread(scales=None) -> list[np.ndarray]:
    """The disc's centre and 8 points on each of the rings of radius 0.1 and 0.18."""
    k_tip = (scales or SCALES).tip
    refs = [np.zeros(8)]
    for radius in (0.1, 0.18):
        for k in range(8):
            g = k_tip * radius * np.array([np.cos(k * np.pi / 4), np.sin(k * np.pi / 4)])
            refs.append(np.array([0, 0, 0, 0, g[0], g[1], 0, 0.0]))
    return refs


def task(running_tip_weight: float = 10.0, running_action_weight: float = 1.0,
         terminal_tip_weight: float = 10.0, scales=None) -> hygipo.Task:
    # Running cost on the fingertip distance² and |a|² (Gymnasium's reward is −distance −
    # |a|²; the weight 10 on distance² has the slope of −distance at 5 cm); the terminal weight
    # asks to be at the target at the end, and the terminal distance is measured over the
    # components it weighs (the fingertip). Start: the arm stretched along x at rest (the
    # centre of Gymnasium's start distribution). Weights are per m² and per unit action²; they
    # are converted to the learner's scaled coordinates here.
    sc = scales or SCALES
    wt, wT = running_tip_weight / sc.tip**2, terminal_tip_weight / sc.tip**2
    return hygipo.Task(horizon=HORIZON, initial_state=[0, 0, 0, 0, sc.tip * (L0 + L1), 0, 0, 0],
                       running_weight=[0, 0, 0, 0, wt, wt, running_action_weight, running_action_weight],
                       terminal_weight=[0, 0, 0, 0, wT, wT, 0, 0],
                       training_references=lambda seed: sample_target(seed, sc),
                       reference_spread=target_spread(sc))


def policy(hidden=(32, 32)):
    return hygipo.mlp_policy(8, 2, hidden, reference_inputs=[4, 5])


# Learner settings (docs/reacher_hygipo.md; chosen on tuning seeds 100 and 101, never a reported
# seed): the episode's start is random (Gymnasium's reset), so the update keeps each rollout's
# measured start (start_correction false); the function-space damping over the spread of
# targets is on (without it the policy changes where no rollout of the batch went); weaker step
# damping than the quadcopter's (ε = 0.01: the best mean Gym return of the settings tried).
LEARNER = {"start_correction": False, "output_regularization": 0.1, "step_regularization": 0.01}
BATCH_SIZE = 20  # references (real episodes) per update: the dominant setting (docs/reacher_hygipo.md)
WEIGHTS = {"running_tip_weight": 10.0, "running_action_weight": 1.0, "terminal_tip_weight": 10.0}


def train(out: str, *, updates: int = 200 // BATCH_SIZE, batch_size: int = BATCH_SIZE, seed: int = 0, trials: int = 1,
          test_count: int = 20, gear: float = 180.0, armature: float = 1.0, damping: float = 0.0,
          learner=None, quiet: bool = False, resume: bool = False, scales=None, weights=None,
          hidden=(32, 32), real=None):
    """``real``: None for Gymnasium's Reacher-v5, or any hygipo real system (e.g.
    ``hygipo.model_system(nominal_model(..., scales=scales))``)."""
    sc = scales or SCALES
    w = dict(WEIGHTS, **(weights or {}))
    system = reacher_system(sc) if real is None else real
    result = hygipo.train_system(
        nominal_model(gear, armature, damping, scales=sc), policy(hidden), system, task(scales=sc, **w), out,
        learner=LEARNER if learner is None else learner, updates=updates, batch_size=batch_size, test_count=test_count,
        seed=seed, trials=trials, threads=1, step_seconds=DT_SIM * SUBSTEPS,
        state_names=["q0", "q1", "qd0", "qd1", "tip_x", "tip_y", "a0_prev", "a1_prev"],
        input_names=["a0", "a1"],
        description={"example": "reacher", "gear": gear, "armature": armature, "damping": damping,
                     "scales": {"tip": sc.tip, "rate": sc.rate, "action": sc.action}, "weights": w},
        quiet=quiet, resume=resume)
    result["episodes"] = getattr(system, "episodes", [])
    return result


def mlp_forward(theta, layers, x, g):
    """The policy u = h([x, g]; θ) in numpy (tanh hidden layers, linear output; θ in PyTorch
    state_dict order), for evaluating a trained θ outside the learner."""
    z, i = np.concatenate([x, g]), 0
    for k in range(len(layers) - 1):
        W = theta[i:i + layers[k] * layers[k + 1]].reshape(layers[k + 1], layers[k])
        i += W.size
        z = W @ z + theta[i:i + layers[k + 1]]
        i += layers[k + 1]
        if k < len(layers) - 2:
            z = np.tanh(z)
    return z


def gym_evaluate(controller, episodes: int = 50, seed0: int = 10_000, scales=None):
    """Gymnasium's return and the final fingertip distance [m] of ``controller(x, ref) → u`` on
    Reacher-v5 over ``episodes`` fixed episodes (reset seed and target seed0 + i; seeds ≥ 10000
    are used by no training run). Returns (mean return, mean final distance, per-episode lists)."""
    import gymnasium as gym
    sc = scales or SCALES
    env = gym.make("Reacher-v5")
    rets, dists = [], []
    for i in range(episodes):
        ref = sample_target(seed0 + i, sc)
        reset_to_target(env, None, ref, seed0 + i, sc)
        ret = 0.0
        for _ in range(HORIZON):
            u = np.asarray(controller(arm_state(env, sc), ref), dtype=np.float64)
            _o, r, _te, _tr, _i = env.step(sc.action * u)
            ret += float(r)
        tip = env.unwrapped.get_body_com("fingertip")[0:2]
        rets.append(ret)
        dists.append(float(np.linalg.norm(tip - ref[4:6] / sc.tip)))
    env.close()
    return float(np.mean(rets)), float(np.mean(dists)), rets, dists


def model_evaluate(controller, model, episodes: int = 50, seed0: int = 10_000, scales=None):
    """As gym_evaluate on a hygipo model (x_next = model.step(x, u)) from the task's start:
    the Gymnasium-style return −Σ(|tip − g| + |action·u|²) and the final distance [m]."""
    sc = scales or SCALES
    rets, dists = [], []
    for i in range(episodes):
        ref = sample_target(seed0 + i, sc)
        x = np.array([0, 0, 0, 0, sc.tip * (L0 + L1), 0, 0, 0.0])
        ret = 0.0
        for _ in range(HORIZON):
            u = np.asarray(controller(x, ref), dtype=np.float64)
            x = np.asarray(model.step(x, u))
            ret -= float(np.linalg.norm(x[4:6] - ref[4:6]) / sc.tip + np.sum((sc.action * u) ** 2))
        rets.append(ret)
        dists.append(float(np.linalg.norm(x[4:6] - ref[4:6]) / sc.tip))
    return float(np.mean(rets)), float(np.mean(dists)), rets, dists


if __name__ == "__main__":
    import argparse
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--updates", type=int, default=200 // BATCH_SIZE)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--trials", type=int, default=1)
    ap.add_argument("--gear", type=float, default=180.0)
    ap.add_argument("--armature", type=float, default=1.0)
    ap.add_argument("--damping", type=float, default=0.0)
    ap.add_argument("--resume", action="store_true")
    a = ap.parse_args()
    r = train(a.out, updates=a.updates, seed=a.seed, trials=a.trials, gear=a.gear,
              armature=a.armature, damping=a.damping, resume=a.resume)
    d = r["summary"]["final_terminal_distance"]  # in the learner's units (tip scale)
    print("final fingertip distance [m]", d["mean"] / SCALES.tip)
