//! Forward kinematics, RNEA, CRBA and ABA over the generic scalar (Featherstone, "Rigid Body
//! Dynamics Algorithms", 2008, chapters 5-7; body-frame quantities as in Pinocchio).
//!
//! Each algorithm is split in two: a public function in Pinocchio's `q, v` conventions, and a
//! `*_from_kinematics` pass that works on a [`Data`] whose placements and velocities were filled by
//! [`kinematics`] from an explicit root placement. The second form lets a caller parametrise the
//! floating base as it likes (the [`super::Robot`] uses Euler angles) without converting to a
//! quaternion, and lets derivative strategies reuse the passes.

use super::linalg::{cholesky_in_place, cholesky_solve_in_place};
use super::model::{JointKind, Model};
use super::spatial::{
    affine_const, c, dot_const, lift3, scale_const, zero, zero3, Force, Inertia, Motion, Sym6,
    Transform,
};
use super::RbdError;
use crate::Scalar;

/// Work space of the algorithms for one model (Pinocchio's `Data`). Allocated once by
/// [`Data::new`]; the algorithms then run without allocating.
#[derive(Clone, Debug)]
pub struct Data<T> {
    /// Placement of each body in its parent body (`parentMbody`, the world for root bodies).
    pub li_m_i: Vec<Transform<T>>,
    /// Placement of each body in the world.
    pub o_m_i: Vec<Transform<T>>,
    /// Spatial velocity of each body, in its own frame.
    pub v: Vec<Motion<T>>,
    /// Spatial acceleration of each body in its own frame, offset by gravity (the world
    /// "accelerates" at `-g`, Featherstone's trick), as left by RNEA or ABA.
    pub a: Vec<Motion<T>>,
    /// Body forces of RNEA (transmitted to the parent through the joint), body frame.
    pub f: Vec<Force<T>>,
    /// Generalized forces of the last RNEA (`nv`).
    pub tau: Vec<T>,
    /// Generalized accelerations of the last ABA (`nv`).
    pub ddq: Vec<T>,
    /// Joint-space inertia matrix of the last CRBA, `nv x nv`, row-major, both triangles filled.
    pub mass_matrix: Vec<T>,
    ia: Vec<Sym6<T>>,
    pa: Vec<Force<T>>,
    u_f: Vec<Force<T>>,
    dinv: Vec<T>,
    u: Vec<T>,
    cbias: Vec<Motion<T>>,
    ic: Vec<Inertia<T>>,
}

impl<T: Scalar> Data<T> {
    pub fn new(model: &Model) -> Self {
        let nb = model.bodies.len();
        let nv = model.nv();
        Data {
            li_m_i: vec![Transform::identity(); nb],
            o_m_i: vec![Transform::identity(); nb],
            v: vec![Motion::zero(); nb],
            a: vec![Motion::zero(); nb],
            f: vec![Force::zero(); nb],
            tau: vec![zero(); nv],
            ddq: vec![zero(); nv],
            mass_matrix: vec![zero(); nv * nv],
            ia: vec![Sym6::from_inertia(&Inertia::zero()); nb],
            pa: vec![Force::zero(); nb],
            u_f: vec![Force::zero(); nb],
            dinv: vec![zero(); nb],
            u: vec![zero(); nb],
            cbias: vec![Motion::zero(); nb],
            ic: vec![Inertia::zero(); nb],
        }
    }

    /// World placement of a frame (after [`forward_kinematics`] or [`kinematics`]). Frame indices
    /// come from [`Model::frame_id`] of the model this `Data` was built for.
    pub fn frame_placement(&self, model: &Model, frame: usize) -> Transform<T> {
        let f = &model.frames[frame];
        let local = Transform::lift(&f.placement);
        match f.body {
            Some(b) => self.o_m_i[b].compose(&local),
            None => local,
        }
    }

    /// World position of a frame's origin.
    pub fn frame_position(&self, model: &Model, frame: usize) -> [T; 3] {
        let f = &model.frames[frame];
        let p = lift3(&f.placement.pos);
        match f.body {
            Some(b) => self.o_m_i[b].act_point(&p),
            None => p,
        }
    }

    /// World-frame linear velocity of a frame's origin (Pinocchio's `LOCAL_WORLD_ALIGNED` linear
    /// part); needs the velocities of [`forward_kinematics`].
    pub fn frame_linear_velocity(&self, model: &Model, frame: usize) -> [T; 3] {
        let f = &model.frames[frame];
        match f.body {
            Some(b) => {
                let v = &self.v[b];
                let p = lift3(&f.placement.pos);
                let local = super::spatial::add3(&v.lin, &super::spatial::cross3(&v.ang, &p));
                super::spatial::mv3(&self.o_m_i[b].rot, &local)
            }
            None => zero3(),
        }
    }

    /// World-frame angular velocity of a frame.
    pub fn frame_angular_velocity(&self, model: &Model, frame: usize) -> [T; 3] {
        match model.frames[frame].body {
            Some(b) => super::spatial::mv3(&self.o_m_i[b].rot, &self.v[b].ang),
            None => zero3(),
        }
    }
}

fn check(what: &'static str, expected: usize, got: usize) -> Result<(), RbdError> {
    if expected == got {
        Ok(())
    } else {
        Err(RbdError::Dimension {
            what,
            expected,
            got,
        })
    }
}

fn check_data<T>(model: &Model, data: &Data<T>) -> Result<(), RbdError> {
    check(
        "Data bodies (Data built for another model)",
        model.bodies.len(),
        data.v.len(),
    )?;
    check(
        "Data nv (Data built for another model)",
        model.nv(),
        data.tau.len(),
    )
}

/// Rotation of a unit quaternion `(x, y, z, w)`; a non-unit one is normalised on the way.
pub fn rotation_from_quaternion<T: Scalar>(x: T, y: T, z: T, w: T) -> [[T; 3]; 3] {
    let one = c::<T>(1.0);
    let s = c::<T>(2.0) / (x * x + y * y + z * z + w * w);
    let (xx, yy, zz) = (x * x * s, y * y * s, z * z * s);
    let (xy, xz, yz) = (x * y * s, x * z * s, y * z * s);
    let (xw, yw, zw) = (x * w * s, y * w * s, z * w * s);
    [
        [one - (yy + zz), xy - zw, xz + yw],
        [xy + zw, one - (xx + zz), yz - xw],
        [xz - yw, yz + xw, one - (xx + yy)],
    ]
}

/// Root placement and joint positions from a Pinocchio configuration.
fn split_q<'q, T: Scalar>(model: &Model, q: &'q [T]) -> Result<(Transform<T>, &'q [T]), RbdError> {
    check("q", model.nq(), q.len())?;
    if model.is_floating() {
        let rot = rotation_from_quaternion(q[3], q[4], q[5], q[6]);
        Ok((
            Transform {
                rot,
                pos: [q[0], q[1], q[2]],
            },
            &q[7..],
        ))
    } else {
        Ok((Transform::identity(), q))
    }
}

/// `parentMbody` of a one-degree-of-freedom joint at position `q`.
fn joint_placement<T: Scalar>(kind: &JointKind, placement: &Transform<f64>, q: T) -> Transform<T> {
    let pr = &placement.rot;
    match kind {
        JointKind::Revolute { axis: a } => {
            // R_J = a a^T + cos q (I - a a^T) + sin q [a]x, with the constant zeros skipped.
            let (s, cq) = q.sin_cos();
            let skew = [[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]];
            let mut rj = [[zero::<T>(); 3]; 3];
            for i in 0..3 {
                for j in 0..3 {
                    let g = a[i] * a[j];
                    let id = if i == j { 1.0 } else { 0.0 };
                    rj[i][j] = affine_const(g, &[(cq, id - g), (s, skew[i][j])]);
                }
            }
            let mut rot = [[zero::<T>(); 3]; 3];
            for i in 0..3 {
                for j in 0..3 {
                    rot[i][j] = dot_const(&pr[i], &[rj[0][j], rj[1][j], rj[2][j]]);
                }
            }
            Transform {
                rot,
                pos: lift3(&placement.pos),
            }
        }
        JointKind::Prismatic { axis: a } => {
            let ra = [
                pr[0][0] * a[0] + pr[0][1] * a[1] + pr[0][2] * a[2],
                pr[1][0] * a[0] + pr[1][1] * a[1] + pr[1][2] * a[2],
                pr[2][0] * a[0] + pr[2][1] * a[1] + pr[2][2] * a[2],
            ];
            let p = &placement.pos;
            Transform {
                rot: super::spatial::lift33(pr),
                pos: [
                    affine_const(p[0], &[(q, ra[0])]),
                    affine_const(p[1], &[(q, ra[1])]),
                    affine_const(p[2], &[(q, ra[2])]),
                ],
            }
        }
        // Never reached: the free flyer's placement is the root placement given by the caller.
        JointKind::FreeFlyer => Transform::identity(),
    }
}

/// `S q'` of a one-degree-of-freedom joint.
fn joint_motion<T: Scalar>(kind: &JointKind, qd: T) -> Motion<T> {
    match kind {
        JointKind::Revolute { axis } => Motion {
            ang: scale_const(axis, qd),
            lin: zero3(),
        },
        JointKind::Prismatic { axis } => Motion {
            ang: zero3(),
            lin: scale_const(axis, qd),
        },
        JointKind::FreeFlyer => Motion::zero(),
    }
}

/// `S^T f` of a one-degree-of-freedom joint.
fn joint_force<T: Scalar>(kind: &JointKind, f: &Force<T>) -> T {
    match kind {
        JointKind::Revolute { axis } => dot_const(axis, &f.ang),
        JointKind::Prismatic { axis } => dot_const(axis, &f.lin),
        JointKind::FreeFlyer => zero(),
    }
}

/// The motion subspace `(s_ang, s_lin)` of a one-degree-of-freedom joint.
fn joint_subspace(kind: &JointKind) -> ([f64; 3], [f64; 3]) {
    match kind {
        JointKind::Revolute { axis } => (*axis, [0.0; 3]),
        JointKind::Prismatic { axis } => ([0.0; 3], *axis),
        JointKind::FreeFlyer => ([0.0; 3], [0.0; 3]),
    }
}

/// Pinocchio's 6-vector (linear, angular) to a motion.
fn motion_from_pin<T: Scalar>(x: &[T]) -> Motion<T> {
    Motion {
        lin: [x[0], x[1], x[2]],
        ang: [x[3], x[4], x[5]],
    }
}

fn force_from_pin<T: Scalar>(x: &[T]) -> Force<T> {
    Force {
        lin: [x[0], x[1], x[2]],
        ang: [x[3], x[4], x[5]],
    }
}

fn write_pin<T: Scalar>(lin: &[T; 3], ang: &[T; 3], out: &mut [T]) {
    out[..3].copy_from_slice(lin);
    out[3..6].copy_from_slice(ang);
}

fn gravity_motion<T: Scalar>(model: &Model) -> Motion<T> {
    let g = &model.gravity;
    Motion {
        ang: zero3(),
        lin: [c(-g[0]), c(-g[1]), c(-g[2])],
    }
}

/// Body placements (and velocities if `v` is given, Pinocchio layout) for an explicit root
/// placement `oMroot` (ignored for a fixed root) and joint positions `qj` (`n_joints`).
pub fn kinematics<T: Scalar>(
    model: &Model,
    data: &mut Data<T>,
    root: &Transform<T>,
    qj: &[T],
    v: Option<&[T]>,
) -> Result<(), RbdError> {
    check_data(model, data)?;
    check("joint positions", model.n_joints(), qj.len())?;
    if let Some(v) = v {
        check("v", model.nv(), v.len())?;
    }
    let q_offset = if model.is_floating() { 7 } else { 0 };
    for (i, body) in model.bodies.iter().enumerate() {
        let li = match body.kind {
            JointKind::FreeFlyer => *root,
            ref kind => joint_placement(kind, &body.placement, qj[body.idx_q - q_offset]),
        };
        data.o_m_i[i] = match body.parent {
            Some(p) => data.o_m_i[p].compose(&li),
            None => li,
        };
        data.li_m_i[i] = li;
        if let Some(v) = v {
            data.v[i] = match body.kind {
                JointKind::FreeFlyer => motion_from_pin(&v[0..6]),
                ref kind => {
                    let vj = joint_motion(kind, v[body.idx_v]);
                    match body.parent {
                        Some(p) => li.inv_act_motion(&data.v[p]).add(&vj),
                        None => vj,
                    }
                }
            };
        }
    }
    Ok(())
}

/// Placements and velocities of every body for a Pinocchio configuration `q` and velocity `v`;
/// read frames with [`Data::frame_position`] and friends.
pub fn forward_kinematics<T: Scalar>(
    model: &Model,
    data: &mut Data<T>,
    q: &[T],
    v: &[T],
) -> Result<(), RbdError> {
    let (root, qj) = split_q(model, q)?;
    kinematics(model, data, &root, qj, Some(v))
}

/// Inverse dynamics `tau = M(q) a + h(q, v) - sum J^T f_ext` (Pinocchio's `rnea`).
pub fn rnea<'d, T: Scalar>(
    model: &Model,
    data: &'d mut Data<T>,
    q: &[T],
    v: &[T],
    a: &[T],
) -> Result<&'d [T], RbdError> {
    let (root, qj) = split_q(model, q)?;
    kinematics(model, data, &root, qj, Some(v))?;
    rnea_from_kinematics(model, data, v, a, None)?;
    Ok(&data.tau)
}

/// [`rnea`] with one external force per body, in the body frame (acting on the body).
pub fn rnea_with_forces<'d, T: Scalar>(
    model: &Model,
    data: &'d mut Data<T>,
    q: &[T],
    v: &[T],
    a: &[T],
    fext: &[Force<T>],
) -> Result<&'d [T], RbdError> {
    let (root, qj) = split_q(model, q)?;
    kinematics(model, data, &root, qj, Some(v))?;
    rnea_from_kinematics(model, data, v, a, Some(fext))?;
    Ok(&data.tau)
}

/// The two RNEA sweeps on placements and velocities already in `data` ([`kinematics`] with `v`).
pub fn rnea_from_kinematics<T: Scalar>(
    model: &Model,
    data: &mut Data<T>,
    v: &[T],
    a: &[T],
    fext: Option<&[Force<T>]>,
) -> Result<(), RbdError> {
    check_data(model, data)?;
    check("v", model.nv(), v.len())?;
    check("a", model.nv(), a.len())?;
    if let Some(f) = fext {
        check(
            "external forces (one per body)",
            model.bodies.len(),
            f.len(),
        )?;
    }
    let a_world = gravity_motion::<T>(model);
    for (i, body) in model.bodies.iter().enumerate() {
        let li = &data.li_m_i[i];
        let a_parent = match body.parent {
            Some(p) => li.inv_act_motion(&data.a[p]),
            None => li.inv_act_motion(&a_world),
        };
        let vi = data.v[i];
        data.a[i] = match body.kind {
            JointKind::FreeFlyer => a_parent.add(&motion_from_pin(&a[0..6])),
            ref kind => {
                let vj = joint_motion(kind, v[body.idx_v]);
                a_parent
                    .add(&joint_motion(kind, a[body.idx_v]))
                    .add(&vi.cross_motion(&vj))
            }
        };
        let inertia = Inertia::lift(&body.inertia);
        let mut f = inertia
            .mul_motion(&data.a[i])
            .add(&vi.cross_force(&inertia.mul_motion(&vi)));
        if let Some(fe) = fext {
            f = f.sub(&fe[i]);
        }
        data.f[i] = f;
    }
    for (i, body) in model.bodies.iter().enumerate().rev() {
        let f = data.f[i];
        match body.kind {
            JointKind::FreeFlyer => write_pin(&f.lin, &f.ang, &mut data.tau[0..6]),
            ref kind => data.tau[body.idx_v] = joint_force(kind, &f),
        }
        if let Some(p) = body.parent {
            let fp = data.li_m_i[i].act_force(&f);
            data.f[p] = data.f[p].add(&fp);
        }
    }
    Ok(())
}

/// Joint-space inertia matrix `M(q)` (composite rigid-body algorithm), `nv x nv` row-major.
pub fn crba<'d, T: Scalar>(
    model: &Model,
    data: &'d mut Data<T>,
    q: &[T],
) -> Result<&'d [T], RbdError> {
    let (root, qj) = split_q(model, q)?;
    kinematics(model, data, &root, qj, None)?;
    crba_from_kinematics(model, data)?;
    Ok(&data.mass_matrix)
}

/// CRBA on the placements already in `data`.
pub fn crba_from_kinematics<T: Scalar>(model: &Model, data: &mut Data<T>) -> Result<(), RbdError> {
    check_data(model, data)?;
    let nv = model.nv();
    for (i, body) in model.bodies.iter().enumerate() {
        data.ic[i] = Inertia::lift(&body.inertia);
    }
    for i in (0..model.bodies.len()).rev() {
        let body = &model.bodies[i];
        let ic = data.ic[i];
        match body.kind {
            JointKind::FreeFlyer => {
                // Columns of the base block: Ic times the unit motions, Pinocchio order.
                for k in 0..6 {
                    let mut unit = [zero::<T>(); 6];
                    unit[k] = c(1.0);
                    let f = ic.mul_motion(&motion_from_pin(&unit));
                    for (r, val) in f.lin.iter().chain(f.ang.iter()).enumerate() {
                        data.mass_matrix[r * nv + k] = *val;
                    }
                }
            }
            ref kind => {
                let (s_ang, s_lin) = joint_subspace(kind);
                let mut f = Sym6::from_inertia(&ic).mul_const_motion(&s_ang, &s_lin);
                let col = body.idx_v;
                data.mass_matrix[col * nv + col] = joint_force(kind, &f);
                let mut j = i;
                while let Some(p) = model.bodies[j].parent {
                    f = data.li_m_i[j].act_force(&f);
                    j = p;
                    let pb = &model.bodies[p];
                    match pb.kind {
                        JointKind::FreeFlyer => {
                            for (r, val) in f.lin.iter().chain(f.ang.iter()).enumerate() {
                                data.mass_matrix[r * nv + col] = *val;
                                data.mass_matrix[col * nv + r] = *val;
                            }
                        }
                        ref pk => {
                            let m = joint_force(pk, &f);
                            data.mass_matrix[pb.idx_v * nv + col] = m;
                            data.mass_matrix[col * nv + pb.idx_v] = m;
                        }
                    }
                }
            }
        }
        if let Some(p) = body.parent {
            let moved = ic.act(&data.li_m_i[i]);
            data.ic[p] = data.ic[p].add(&moved);
        }
    }
    Ok(())
}

/// Forward dynamics `ddq = M^{-1} (tau - h)` by the articulated-body algorithm.
pub fn aba<'d, T: Scalar>(
    model: &Model,
    data: &'d mut Data<T>,
    q: &[T],
    v: &[T],
    tau: &[T],
) -> Result<&'d [T], RbdError> {
    let (root, qj) = split_q(model, q)?;
    kinematics(model, data, &root, qj, Some(v))?;
    aba_from_kinematics(model, data, v, tau, None)?;
    Ok(&data.ddq)
}

/// [`aba`] with one external force per body, in the body frame.
pub fn aba_with_forces<'d, T: Scalar>(
    model: &Model,
    data: &'d mut Data<T>,
    q: &[T],
    v: &[T],
    tau: &[T],
    fext: &[Force<T>],
) -> Result<&'d [T], RbdError> {
    let (root, qj) = split_q(model, q)?;
    kinematics(model, data, &root, qj, Some(v))?;
    aba_from_kinematics(model, data, v, tau, Some(fext))?;
    Ok(&data.ddq)
}

/// The ABA sweeps on placements and velocities already in `data` ([`kinematics`] with `v`).
pub fn aba_from_kinematics<T: Scalar>(
    model: &Model,
    data: &mut Data<T>,
    v: &[T],
    tau: &[T],
    fext: Option<&[Force<T>]>,
) -> Result<(), RbdError> {
    check_data(model, data)?;
    check("v", model.nv(), v.len())?;
    check("tau", model.nv(), tau.len())?;
    if let Some(f) = fext {
        check(
            "external forces (one per body)",
            model.bodies.len(),
            f.len(),
        )?;
    }
    for (i, body) in model.bodies.iter().enumerate() {
        let vi = data.v[i];
        data.cbias[i] = match body.kind {
            JointKind::FreeFlyer => Motion::zero(),
            ref kind => vi.cross_motion(&joint_motion(kind, v[body.idx_v])),
        };
        let inertia = Inertia::lift(&body.inertia);
        data.ia[i] = Sym6::from_inertia(&inertia);
        let mut pa = vi.cross_force(&inertia.mul_motion(&vi));
        if let Some(fe) = fext {
            pa = pa.sub(&fe[i]);
        }
        data.pa[i] = pa;
    }
    for i in (0..model.bodies.len()).rev() {
        let body = &model.bodies[i];
        if body.kind == JointKind::FreeFlyer {
            continue;
        }
        let (s_ang, s_lin) = joint_subspace(&body.kind);
        let u_f = data.ia[i].mul_const_motion(&s_ang, &s_lin);
        let d = joint_force(&body.kind, &u_f);
        let dinv = d.recip();
        let u = tau[body.idx_v] - joint_force(&body.kind, &data.pa[i]);
        data.u_f[i] = u_f;
        data.dinv[i] = dinv;
        data.u[i] = u;
        if let Some(p) = body.parent {
            let ia = data.ia[i].sub_outer(&u_f, dinv);
            let pa = data.pa[i]
                .add(&ia.mul_motion(&data.cbias[i]))
                .add(&u_f.scale(u * dinv));
            let li = data.li_m_i[i];
            data.ia[p] = data.ia[p].add(&ia.act(&li));
            data.pa[p] = data.pa[p].add(&li.act_force(&pa));
        }
    }
    let a_world = gravity_motion::<T>(model);
    for (i, body) in model.bodies.iter().enumerate() {
        let li = &data.li_m_i[i];
        let a_in = match body.parent {
            Some(p) => li.inv_act_motion(&data.a[p]),
            None => li.inv_act_motion(&a_world),
        }
        .add(&data.cbias[i]);
        match body.kind {
            JointKind::FreeFlyer => {
                // IA a = tau_base - pA, a 6x6 SPD solve in (angular, linear) order.
                let dense = data.ia[i].to_dense();
                let mut l = [zero::<T>(); 36];
                for r in 0..6 {
                    l[r * 6..r * 6 + 6].copy_from_slice(&dense[r]);
                }
                let rhs_f = force_from_pin(&tau[0..6]).sub(&data.pa[i]);
                let mut x = [
                    rhs_f.ang[0],
                    rhs_f.ang[1],
                    rhs_f.ang[2],
                    rhs_f.lin[0],
                    rhs_f.lin[1],
                    rhs_f.lin[2],
                ];
                cholesky_in_place(6, &mut l)?;
                cholesky_solve_in_place(6, &l, &mut x)?;
                let ai = Motion {
                    ang: [x[0], x[1], x[2]],
                    lin: [x[3], x[4], x[5]],
                };
                let dd = Motion {
                    ang: super::spatial::sub3(&ai.ang, &a_in.ang),
                    lin: super::spatial::sub3(&ai.lin, &a_in.lin),
                };
                write_pin(&dd.lin, &dd.ang, &mut data.ddq[0..6]);
                data.a[i] = ai;
            }
            ref kind => {
                let qdd = (data.u[i] - data.u_f[i].dot_motion(&a_in)) * data.dinv[i];
                data.ddq[body.idx_v] = qdd;
                data.a[i] = a_in.add(&joint_motion(kind, qdd));
            }
        }
    }
    Ok(())
}
