#!/usr/bin/env python3
"""Reference fixtures for gnms's rigid-body dynamics, computed with Pinocchio.

Writes small JSON files under tests/fixtures/pinocchio/ that the Rust tests
(codegen/tests/pinocchio_*.rs) compare with, so that no test needs Python.
Every case is drawn from a seeded generator: rerunning the script with the same
Pinocchio gives the same files.

Usage (from the repository root):
    pip install pin example-robot-data
    python3 tools/reference/pinocchio_fixtures.py [--out tests/fixtures/pinocchio] [--cases 6]
                                                  [--third-party PATH/hyq_no_sensors.urdf]

What each file holds (all vectors in Pinocchio's conventions and joint order):
    q, v       configuration and velocity
    a          a random acceleration, and rnea = RNEA(q, v, a)
    tau        a random torque, and aba = ABA(q, v, tau) (the generalized acceleration dv/dt)
    mass_matrix  CRBA M(q), full and symmetric, rows and columns in the order of v
    frames     for each named frame: position (world), rotation (world from frame, row major),
               linear_velocity (world-aligned axes, i.e. d/dt of position: LOCAL_WORLD_ALIGNED)
               and angular_velocity (world axes)
No joint damping or friction enters: Pinocchio's rnea/aba/crba ignore them, and so must
the compared quantities (the URDFs' <dynamics damping> is recorded, not applied).

Joint order. Pinocchio orders joints depth first from the root, siblings sorted by the
name of their joint (for every model here the same as sorting by child link name).
`joint_names` lists them; for HyQ it is lf, lh, rf, rh (HAA, HFE, KFE each), while the
Control Toolbox orders the legs LF, RF, LH, RH: the 36-state vectors below use the
fixture's `joint_names` order, and a consumer permutes by name.

Continuous joints (the cart-pole's pole) are Pinocchio's unbounded revolute joints with
two configuration entries (cos, sin); `q` in the fixture holds the angle (nq = nv) and
`q_pinocchio` the raw configuration.

Floating base: the 36-state Euler layout and Pinocchio's free flyer
--------------------------------------------------------------------
gnms (after the Control Toolbox) uses
    x = [theta (3), p_W (3), q_j (12), omega_B (3), v_B (3), qdot_j (12)]
with
    theta    XYZ Euler angles: R_WB = Rx(theta0) @ Ry(theta1) @ Rz(theta2) (intrinsic x, y', z'')
    p_W      position of the trunk frame origin in the world
    omega_B  angular velocity of the trunk, in trunk (body) axes
    v_B      linear velocity of the trunk frame origin, in trunk axes (so dp_W/dt = R_WB v_B)
Pinocchio's free flyer uses
    q = [p_W (3), quaternion of R_WB as (x, y, z, w) (4), q_j]      (nq = 19)
    v = [v_B (3), omega_B (3), qdot_j]                               (nv = 18)
so the map is: q[0:3] = p_W, q[3:7] = quat(R_WB(theta)) with w >= 0, q[7:] = q_j;
v[0:3] = v_B, v[3:6] = omega_B, v[6:] = qdot_j: linear and angular swap places, both in
the body frame. Pinocchio's acceleration a = dv/dt is the time derivative of these body
components, so in the 36-state derivative d(omega_B)/dt = aba[3:6], d(v_B)/dt = aba[0:3],
qddot_j = aba[6:]. The rest of the derivative is kinematic:
    dtheta/dt = E(theta)^-1 omega_B, with E = [Rz^T Ry^T e_x, Rz^T e_y, e_z],
    dp_W/dt = R_WB v_B,  dq_j/dt = qdot_j.
The free-flyer fixture records, per case, `euler_state` (36), `euler_state_derivative`
(36, no contact, joint torques `tau[6:]`, zero base wrench) and the same with the soft
contact model below (`euler_state_derivative_contact`, with `contact_forces`).

Soft contact (ct-notes section 3, the Control Toolbox's EEContactModel as the authors used
it for HyQ): for each foot with world position p and world linear velocity w,
    s = 1 / (1 + exp(alpha * p_z))                    (SIGMOID smoothing of the damper)
    F = -d * w * s                                     (all three components)
    F_z += k * exp(-alpha_n * (p_z - z_offset))        (always-on exponential normal spring)
with k = 5000, d = 1000, alpha = 100, alpha_n = 100, z_offset = -0.02, applied at the foot
point as a pure force in world axes (Pinocchio's fext, converted into each joint's frame).
"""

import argparse
import importlib.metadata
import json
import math
import os
import sys

import numpy as np
import pinocchio as pin

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
GRAVITY = [0.0, 0.0, -9.81]
HYQ_FEET = ["lf_foot", "lh_foot", "rf_foot", "rh_foot"]
CONTACT = {"k": 5000.0, "d": 1000.0, "alpha": 100.0, "alpha_n": 100.0, "z_offset": -0.02,
           "smoothing": "sigmoid"}
# Agreement required between our models/hyq.urdf and the third-party file (relative to the
# largest entry of each quantity): the composed inertials are exact to rounding.
AGREEMENT_TOL = 1e-12


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def euler_xyz_to_matrix(theta):
    """R_WB = Rx(theta0) Ry(theta1) Rz(theta2)."""
    return rot_x(theta[0]) @ rot_y(theta[1]) @ rot_z(theta[2])


def euler_rate_matrix(theta):
    """E with omega_B = E(theta) dtheta/dt for R_WB = Rx Ry Rz."""
    ry, rz = rot_y(theta[1]), rot_z(theta[2])
    ex, ey, ez = np.eye(3)
    return np.column_stack([rz.T @ ry.T @ ex, rz.T @ ey, ez])


def self_check_euler():
    """Finite-difference check that E maps Euler rates to body angular velocity."""
    rng = np.random.default_rng(1)
    theta = rng.uniform(-0.8, 0.8, 3)
    rate = rng.normal(size=3)
    h = 1e-6
    r_dot = (euler_xyz_to_matrix(theta + h * rate) - euler_xyz_to_matrix(theta - h * rate)) / (2 * h)
    skew = euler_xyz_to_matrix(theta).T @ r_dot
    omega_b = np.array([skew[2, 1], skew[0, 2], skew[1, 0]])
    assert np.allclose(omega_b, euler_rate_matrix(theta) @ rate, atol=1e-8), "Euler rate map"


def third_party_hyq(path_arg):
    """The upstream HyQ URDF: --third-party, else the example-robot-data install."""
    if path_arg:
        return path_arg
    dist = importlib.metadata.distribution("example-robot-data")
    rel = "cmeel.prefix/share/example-robot-data/robots/hyq_description/robots/hyq_no_sensors.urdf"
    return str(dist.locate_file(rel))


def build(urdf, free_flyer):
    if free_flyer:
        model = pin.buildModelFromUrdf(urdf, pin.JointModelFreeFlyer())
    else:
        model = pin.buildModelFromUrdf(urdf)
    model.gravity = pin.Motion(np.array(GRAVITY), np.zeros(3))
    return model


def joint_names(model):
    """Names of the joints with coordinates, in Pinocchio's order, without the free flyer."""
    return [model.names[j] for j in range(1, model.njoints)
            if model.joints[j].shortname() != "JointModelFreeFlyer"]


def is_unbounded(model, j):
    return model.joints[j].nq == 2 and model.joints[j].nv == 1


def angles_to_pin_q(model, q_angles):
    """Our configuration (one entry per joint coordinate, free flyer as Pinocchio's 7) to Pinocchio's."""
    out, k = [], 0
    for j in range(1, model.njoints):
        jm = model.joints[j]
        if jm.shortname() == "JointModelFreeFlyer":
            out.extend(q_angles[k:k + 7])
            k += 7
        elif is_unbounded(model, j):
            out.extend([math.cos(q_angles[k]), math.sin(q_angles[k])])
            k += 1
        else:
            out.extend(q_angles[k:k + jm.nq])
            k += jm.nq
    return np.array(out)


def frame_kinematics(model, data, q, v, frame_names):
    pin.forwardKinematics(model, data, q, v)
    pin.updateFramePlacements(model, data)
    out = {}
    for name in frame_names:
        fid = model.getFrameId(name)
        assert fid < model.nframes, f"frame {name} missing"
        m = data.oMf[fid]
        vel = pin.getFrameVelocity(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        out[name] = {"position": m.translation.tolist(),
                     "rotation": m.rotation.reshape(-1).tolist(),
                     "linear_velocity": vel.linear.tolist(),
                     "angular_velocity": vel.angular.tolist()}
    return out


def dynamics(model, q, v, a, tau, frame_names):
    data = model.createData()
    rnea = pin.rnea(model, data, q, v, a).copy()
    mass = pin.crba(model, data, q).copy()
    mass = np.triu(mass) + np.triu(mass, 1).T
    aba = pin.aba(model, data, q, v, tau).copy()
    return {"rnea": rnea, "mass_matrix": mass, "aba": aba,
            "frames": frame_kinematics(model, data, q, v, frame_names)}


def contact_forces(frames):
    c = CONTACT
    forces = {}
    for name, fk in frames.items():
        z = fk["position"][2]
        w = np.array(fk["linear_velocity"])
        s = 1.0 / (1.0 + math.exp(c["alpha"] * z))
        f = -c["d"] * w * s
        f[2] += c["k"] * math.exp(-c["alpha_n"] * (z - c["z_offset"]))
        forces[name] = f
    return forces


def aba_with_forces(model, q, v, tau, forces):
    """ABA with world-axis point forces at frames, converted to each parent joint's frame."""
    data = model.createData()
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    fext = [pin.Force.Zero() for _ in range(model.njoints)]
    for name, f in forces.items():
        fid = model.getFrameId(name)
        joint = model.frames[fid].parentJoint
        p = data.oMf[fid].translation
        f_world = pin.Force(f, np.cross(p, f))  # about the world origin, world axes
        fext[joint] = fext[joint] + data.oMi[joint].actInv(f_world)
    return pin.aba(model, data, q, v, tau, fext).copy()


def euler_derivative(theta, v_pin, a_pin):
    """36-state derivative from Pinocchio's free-flyer v and a (see the module docstring)."""
    r = euler_xyz_to_matrix(theta)
    v_b, omega_b, qd = v_pin[0:3], v_pin[3:6], v_pin[6:]
    return np.concatenate([np.linalg.solve(euler_rate_matrix(theta), omega_b), r @ v_b, qd,
                           a_pin[3:6], a_pin[0:3], a_pin[6:]])


def max_rel_diff(x, y):
    x, y = np.asarray(x, float), np.asarray(y, float)
    return float(np.max(np.abs(x - y)) / max(np.max(np.abs(y)), 1e-300))


def compare_models(ours, theirs, label):
    """Largest relative difference per quantity between two evaluations of the same case."""
    worst = {}
    for key in ("rnea", "mass_matrix", "aba"):
        worst[key] = max_rel_diff(ours[key], theirs[key])
    for name, fk in ours["frames"].items():
        for key in ("position", "linear_velocity"):
            d = max_rel_diff(fk[key], theirs["frames"][name][key])
            worst["frame_" + key] = max(worst.get("frame_" + key, 0.0), d)
    bad = {k: d for k, d in worst.items() if d > AGREEMENT_TOL}
    if bad:
        sys.exit(f"{label}: models/hyq.urdf and the third-party URDF disagree: {bad}")
    return worst


def limits(model, names):
    lo, hi = [], []
    for n in names:
        j = model.getJointId(n)
        if is_unbounded(model, j):
            lo.append(-math.pi)
            hi.append(math.pi)
        else:
            i = model.idx_qs[j]
            lo.append(float(model.lowerPositionLimit[i]))
            hi.append(float(model.upperPositionLimit[i]))
    return np.array(lo), np.array(hi)


def header(model, urdf_rel, root, frame_names, description):
    return {"generator": "tools/reference/pinocchio_fixtures.py",
            "pinocchio_version": pin.__version__,
            "description": description,
            "urdf": urdf_rel,
            "root": root,
            "gravity": GRAVITY,
            "nq": model.nq if root == "free_flyer" else model.nv,
            "nv": model.nv,
            "joint_names": joint_names(model),
            "frame_names": frame_names}


def to_json(d):
    out = {}
    for k, x in d.items():
        if isinstance(x, np.ndarray):
            out[k] = x.tolist()
        elif isinstance(x, dict):
            out[k] = to_json(x)
        else:
            out[k] = x
    return out


def fixed_base_fixture(urdf_rel, frame_names, n, seed, description, tau_scale, third_party=None):
    model = build(os.path.join(REPO, urdf_rel), False)
    names = joint_names(model)
    lo, hi = limits(model, names)
    rng = np.random.default_rng(seed)
    fx = header(model, urdf_rel, "fixed", frame_names, description)
    other = build(third_party, False) if third_party else None
    worst = {}
    cases = []
    for _ in range(n):
        q = rng.uniform(lo, hi)
        v = rng.normal(size=model.nv)
        a = rng.normal(size=model.nv)
        tau = rng.uniform(-tau_scale, tau_scale, model.nv)
        qp = angles_to_pin_q(model, q)
        res = dynamics(model, qp, v, a, tau, frame_names)
        if other is not None:
            for k, d in compare_models(res, dynamics(other, qp, v, a, tau, frame_names),
                                       "fixed base").items():
                worst[k] = max(worst.get(k, 0.0), d)
        case = {"q": q, "v": v, "a": a, "tau": tau}
        if len(qp) != len(q):
            case["q_pinocchio"] = qp
        case.update(res)
        cases.append(to_json(case))
    if other is not None:
        fx["third_party_agreement"] = agreement_record(third_party, worst)
    fx["cases"] = cases
    return fx


def agreement_record(path, worst):
    return {"file": "hyq_no_sensors.urdf (example-robot-data "
                    + importlib.metadata.version("example-robot-data") + ")",
            "max_relative_difference": worst,
            "tolerance": AGREEMENT_TOL}


def hyq_free_flyer_fixture(n, seed, third_party):
    urdf_rel = "models/hyq.urdf"
    model = build(os.path.join(REPO, urdf_rel), True)
    other = build(third_party, True) if third_party else None
    names = joint_names(model)
    lo, hi = limits(model, names)
    rng = np.random.default_rng(seed)
    fx = header(model, urdf_rel, "free_flyer", HYQ_FEET,
                "HyQ on a free-flyer root; our models/hyq.urdf (checked against the third-party file)")
    fx["euler_convention"] = "R_WB = Rx(theta0) Ry(theta1) Rz(theta2)"
    fx["euler_state_layout"] = ["theta_xyz(3)", "p_W(3)", "q_j(12, joint_names order)",
                                "omega_B(3)", "v_B(3)", "qdot_j(12)"]
    fx["contact"] = dict(CONTACT, frames=HYQ_FEET,
                         law="s = 1/(1+exp(alpha z)); F = -d w s; F_z += k exp(-alpha_n (z - z_offset))")
    worst = {}
    cases = []
    for _ in range(n):
        theta = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-math.pi, math.pi)])
        qj = rng.uniform(lo, hi)
        r = euler_xyz_to_matrix(theta)
        quat = pin.Quaternion(r).coeffs().copy()  # x, y, z, w
        if quat[3] < 0:
            quat = -quat
        # Base height such that the lowest foot is within a few centimetres of the ground,
        # where the contact forces are of the order of the robot's weight.
        base_xy = rng.uniform(-1.0, 1.0, 2)
        q0 = np.concatenate([base_xy, [0.0], quat, qj])
        frames0 = frame_kinematics(model, model.createData(), q0, np.zeros(model.nv), HYQ_FEET)
        lowest = min(f["position"][2] for f in frames0.values())
        p = np.array([base_xy[0], base_xy[1], -lowest + rng.uniform(-0.03, 0.05)])
        q = np.concatenate([p, quat, qj])
        v = np.concatenate([rng.normal(scale=0.5, size=6), rng.normal(size=12)])
        a = rng.normal(size=model.nv)
        tau = np.concatenate([np.zeros(6), rng.uniform(-60.0, 60.0, 12)])
        res = dynamics(model, q, v, a, tau, HYQ_FEET)
        if other is not None:
            for k, d in compare_models(res, dynamics(other, q, v, a, tau, HYQ_FEET),
                                       "free flyer").items():
                worst[k] = max(worst.get(k, 0.0), d)
        forces = contact_forces(res["frames"])
        aba_c = aba_with_forces(model, q, v, tau, forces)
        if other is not None:
            d = max_rel_diff(aba_c, aba_with_forces(other, q, v, tau, forces))
            if d > AGREEMENT_TOL:
                sys.exit(f"free flyer with contact: models disagree by {d}")
            worst["aba_contact"] = max(worst.get("aba_contact", 0.0), d)
        x = np.concatenate([theta, p, qj, v[3:6], v[0:3], v[6:]])
        case = {"q": q, "v": v, "a": a, "tau": tau}
        case.update(res)
        case.update({"euler_state": x,
                     "euler_state_derivative": euler_derivative(theta, v, res["aba"]),
                     "contact_forces": {k: f for k, f in forces.items()},
                     "aba_contact": aba_c,
                     "euler_state_derivative_contact": euler_derivative(theta, v, aba_c)})
        cases.append(to_json(case))
    if other is not None:
        fx["third_party_agreement"] = agreement_record(third_party, worst)
    fx["cases"] = cases
    return fx


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=os.path.join(REPO, "tests", "fixtures", "pinocchio"))
    ap.add_argument("--cases", type=int, default=6)
    ap.add_argument("--seed", type=int, default=20180412)
    ap.add_argument("--third-party", default=None,
                    help="path of hyq_no_sensors.urdf (default: from the example-robot-data install)")
    args = ap.parse_args()
    self_check_euler()
    tp = third_party_hyq(args.third_party)
    if not os.path.exists(tp):
        sys.exit(f"third-party HyQ URDF not found at {tp}; pass --third-party")
    os.makedirs(args.out, exist_ok=True)
    n, s = args.cases, args.seed
    fixtures = {
        "hyq_fixed": fixed_base_fixture("models/hyq.urdf", HYQ_FEET, n, s + 1,
                                        "HyQ with the trunk fixed to the world", 60.0, tp),
        "hyq_free_flyer": hyq_free_flyer_fixture(n, s + 2, tp),
        "arm6": fixed_base_fixture("models/arm6.urdf", ["tool0"], n, s + 3,
                                   "6-DoF arm, fixed base", 20.0),
        "cartpole": fixed_base_fixture("models/cartpole.urdf", ["tip"], n, s + 4,
                                       "cart-pole: prismatic cart, continuous pole joint", 5.0),
        "double_pendulum": fixed_base_fixture("models/double_pendulum.urdf", ["tip"], n, s + 5,
                                              "double pendulum, fixed base", 5.0),
    }
    for name, fx in fixtures.items():
        path = os.path.join(args.out, name + ".json")
        with open(path, "w") as fh:
            json.dump(fx, fh, indent=1)
            fh.write("\n")
        agree = fx.get("third_party_agreement", {}).get("max_relative_difference")
        print(f"wrote {os.path.relpath(path, REPO)}: {len(fx['cases'])} cases"
              + (f"; third-party agreement {agree}" if agree else ""))


if __name__ == "__main__":
    main()
