//! A robot = URDF model + contact model + actuation, as a [`GenericModel`] in the Control Toolbox's
//! state layout (see the module doc of [`super`]).

use std::path::Path;

use num_dual::Dual;
use serde::Deserialize;

use super::algorithms::{aba_from_kinematics, kinematics, Data};
use super::contact::{ContactModel, ContactParams};
use super::model::{Model, Root};
use super::spatial::{c, mv3, zero, Force, Transform, M3};
use super::RbdError;
use crate::{GenericModel, Scalar};

fn default_root() -> Root {
    Root::Fixed
}

/// `[robot]` section of a model file.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSection {
    /// URDF path, relative to the model file.
    pub urdf: String,
    /// Identifier for emitted code (default: the model file's stem).
    #[serde(default)]
    pub name: Option<String>,
    #[serde(default = "default_root")]
    pub root: Root,
    #[serde(default)]
    pub gravity: Option<[f64; 3]>,
    /// Joint order in the state (a permutation of all moving joints); default Pinocchio's.
    #[serde(default)]
    pub state_joint_order: Option<Vec<String>>,
    /// Round joint-placement rotation entries within this of 0 or ±1 (see
    /// [`Model::with_snapped_rotations`]); absent: the URDF's values as they are.
    #[serde(default)]
    pub snap_rotations: Option<f64>,
}

/// `[actuation]` section.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActuationSection {
    /// Joints driven by `u`, in `u`'s order; default all, in state order.
    #[serde(default)]
    pub joints: Option<Vec<String>>,
}

/// A model file (TOML), schema in the module doc and `example_model.toml`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    pub robot: RobotSection,
    #[serde(default)]
    pub actuation: ActuationSection,
    #[serde(default)]
    pub contact: Option<ContactParams>,
}

impl RobotConfig {
    pub fn from_toml_str(text: &str) -> Result<Self, RbdError> {
        toml::from_str(text).map_err(|e| RbdError::Config(e.to_string()))
    }
}

/// URDF dynamics with a soft ground contact and a choice of actuated joints; `x' = f(x, u)` in
/// ct's layout.
#[derive(Clone, Debug)]
pub struct Robot {
    name: String,
    pub model: Model,
    pub contact: Option<ContactModel>,
    /// For each joint slot of the state, the joint index in the model's (Pinocchio) order.
    pub state_joints: Vec<usize>,
    /// For each control, the joint index in the model's order.
    pub actuated: Vec<usize>,
}

/// Scratch space of [`Robot::eval_jacobians_with`].
#[derive(Clone, Debug)]
pub struct JacobianWorkspace<T> {
    ws: RobotWorkspace<T>,
    wsd: RobotWorkspace<Dual<T>>,
    m: Vec<T>,
    /// `diag(L)^-2` of the factor in `m` (see [`unit_diagonal`]).
    d2inv: Vec<T>,
    /// `-diag(L)^-2`: the Jacobian columns are `-M^{-1} dID/dx_j` and `M^{-1} e_k = -M^{-1} (-e_k)`,
    /// so solving with the negated diagonal takes the sign off every entry of the right-hand sides
    /// (HyQ: 380 negations fewer in the emitted code).
    neg_d2inv: Vec<T>,
    id: Vec<T>,
    acc: Vec<T>,
    xd: Vec<Dual<T>>,
    ad: Vec<Dual<T>>,
    od: Vec<Dual<T>>,
}

/// Scratch space of [`Robot::eval_with`]: allocate once per scalar type, reuse for every call.
#[derive(Clone, Debug)]
pub struct RobotWorkspace<T> {
    pub data: Data<T>,
    fext: Vec<Force<T>>,
    qj: Vec<T>,
    v: Vec<T>,
    tau: Vec<T>,
}

fn identifier(s: &str) -> String {
    let mut out: String = s
        .chars()
        .map(|ch| if ch.is_ascii_alphanumeric() { ch } else { '_' })
        .collect();
    if out.is_empty() || out.starts_with(|ch: char| ch.is_ascii_digit()) {
        out.insert(0, 'm');
    }
    out
}

fn joint_list(model: &Model, names: &[String], what: &str) -> Result<Vec<usize>, RbdError> {
    let mut seen = vec![false; model.n_joints()];
    let mut out = Vec::with_capacity(names.len());
    for n in names {
        let k = model.joint_index(n)?;
        if seen[k] {
            return Err(RbdError::Config(format!(
                "{what}: joint '{n}' listed twice"
            )));
        }
        seen[k] = true;
        out.push(k);
    }
    Ok(out)
}

impl Robot {
    /// Reads a model file; the URDF path in it is relative to the file.
    pub fn from_toml_file(path: impl AsRef<Path>) -> Result<Self, RbdError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| RbdError::ModelFile {
            path: path.display().to_string(),
            msg: e.to_string(),
        })?;
        let mut cfg = RobotConfig::from_toml_str(&text).map_err(|e| RbdError::ModelFile {
            path: path.display().to_string(),
            msg: e.to_string(),
        })?;
        if cfg.robot.name.is_none() {
            cfg.robot.name = path.file_stem().map(|s| s.to_string_lossy().into_owned());
        }
        let dir = path.parent().unwrap_or(Path::new("."));
        let model = Model::from_urdf_file(dir.join(&cfg.robot.urdf), cfg.robot.root)?;
        Self::from_config(model, &cfg)
    }

    /// Builds from a parsed model and the sections of a model file (its `urdf` and `root` are not
    /// re-read: `model` is used as given).
    pub fn from_config(model: Model, cfg: &RobotConfig) -> Result<Self, RbdError> {
        let model = match cfg.robot.snap_rotations {
            Some(tol) if tol.is_finite() && (0.0..0.1).contains(&tol) => {
                model.with_snapped_rotations(tol)
            }
            Some(tol) => {
                return Err(RbdError::Config(format!(
                    "[robot] snap_rotations = {tol}: expected a small tolerance in [0, 0.1)"
                )))
            }
            None => model,
        };
        let model = match cfg.robot.gravity {
            Some(g) if g.iter().all(|x| x.is_finite()) => model.with_gravity(g),
            Some(_) => return Err(RbdError::Config("[robot] gravity must be finite".into())),
            None => model,
        };
        let name = identifier(cfg.robot.name.as_deref().unwrap_or(&model.name));
        Self::new(
            name,
            model,
            cfg.contact.clone(),
            cfg.robot.state_joint_order.as_deref(),
            cfg.actuation.joints.as_deref(),
        )
    }

    /// `state_joint_order`: all moving joints, in the state's order (default the model's);
    /// `actuated`: joints driven by `u` (default all, in state order).
    pub fn new(
        name: String,
        model: Model,
        contact: Option<ContactParams>,
        state_joint_order: Option<&[String]>,
        actuated: Option<&[String]>,
    ) -> Result<Self, RbdError> {
        let state_joints = match state_joint_order {
            Some(names) => {
                let list = joint_list(&model, names, "[robot] state_joint_order")?;
                if list.len() != model.n_joints() {
                    return Err(RbdError::Config(format!(
                        "[robot] state_joint_order lists {} joints, the URDF has {} moving joints ({})",
                        list.len(),
                        model.n_joints(),
                        model.joint_names().join(", ")
                    )));
                }
                list
            }
            None => (0..model.n_joints()).collect(),
        };
        let actuated = match actuated {
            Some(names) => joint_list(&model, names, "[actuation] joints")?,
            None => state_joints.clone(),
        };
        let contact = contact.map(|p| ContactModel::new(&model, p)).transpose()?;
        Ok(Robot {
            name: identifier(&name),
            model,
            contact,
            state_joints,
            actuated,
        })
    }

    pub fn workspace<T: Scalar>(&self) -> RobotWorkspace<T> {
        let m = &self.model;
        RobotWorkspace {
            data: Data::new(m),
            fext: vec![Force::zero(); m.bodies.len()],
            qj: vec![zero(); m.n_joints()],
            v: vec![zero(); m.nv()],
            tau: vec![zero(); m.nv()],
        }
    }

    fn base_states(&self) -> usize {
        if self.model.is_floating() {
            6
        } else {
            0
        }
    }

    /// Names of the state's joints, in state order.
    pub fn state_joint_names(&self) -> Vec<&str> {
        let names = self.model.joint_names();
        self.state_joints.iter().map(|&k| names[k]).collect()
    }

    /// Index in Pinocchio's velocity vector of coordinate `i` of the state's velocity part
    /// `nu = [omega_B, v_B, q_j' (state order)]` (fixed root: `[q_j']`).
    pub fn velocity_index_in_pinocchio(&self, i: usize) -> usize {
        if self.model.is_floating() {
            match i {
                0..=2 => i + 3,
                3..=5 => i - 3,
                _ => 6 + self.state_joints[i - 6],
            }
        } else {
            self.state_joints[i]
        }
    }

    /// Index in the state's velocity part of the generalized force that control `k` drives.
    pub fn control_index_in_state(&self, k: usize) -> usize {
        let j = self.actuated[k];
        let slot = self.state_joints.iter().position(|&s| s == j).unwrap_or(0);
        self.base_states() + slot
    }

    fn check_len(what: &'static str, expected: usize, got: usize) -> Result<(), RbdError> {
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

    /// Unpacks `x` into Pinocchio's joint positions and velocity, runs the kinematics and the
    /// contact forces (into `ws.fext`, if `contact`); returns the root placement.
    fn prepare<T: Scalar>(
        &self,
        ws: &mut RobotWorkspace<T>,
        x: &[T],
        contact: bool,
    ) -> Result<Transform<T>, RbdError> {
        Self::check_len("x", self.nx(), x.len())?;
        let m = &self.model;
        let n = m.n_joints();
        let nb = self.base_states();
        let floating = m.is_floating();
        // Positions [theta, p, q_j] then velocities [omega, v, q_j'].
        let (pos, vel) = x.split_at(nb + n);
        let root = if floating {
            Transform {
                rot: rotation_from_euler_xyz(pos[0], pos[1], pos[2]),
                pos: [pos[3], pos[4], pos[5]],
            }
        } else {
            Transform::identity()
        };
        let vb = if floating { 6 } else { 0 };
        for (s, &k) in self.state_joints.iter().enumerate() {
            ws.qj[k] = pos[nb + s];
            ws.v[vb + k] = vel[nb + s];
        }
        if floating {
            // Pinocchio's base velocity: linear first.
            ws.v[..3].copy_from_slice(&vel[3..6]);
            ws.v[3..6].copy_from_slice(&vel[0..3]);
        }
        kinematics(m, &mut ws.data, &root, &ws.qj, Some(&ws.v))?;
        match &self.contact {
            Some(cm) if contact => cm.body_forces(m, &ws.data, &mut ws.fext)?,
            _ => ws.fext.iter_mut().for_each(|f| *f = Force::zero()),
        }
        Ok(root)
    }

    /// `f(x, u)` without allocating, on a workspace from [`Robot::workspace`].
    pub fn eval_with<T: Scalar>(
        &self,
        ws: &mut RobotWorkspace<T>,
        x: &[T],
        u: &[T],
        xdot: &mut [T],
    ) -> Result<(), RbdError> {
        Self::check_len("u", self.nu(), u.len())?;
        Self::check_len("xdot", self.nx(), xdot.len())?;
        let root = self.prepare(ws, x, true)?;
        let m = &self.model;
        let n = m.n_joints();
        let nb = self.base_states();
        let floating = m.is_floating();
        let (pos, vel) = x.split_at(nb + n);
        let vb = if floating { 6 } else { 0 };
        for t in ws.tau.iter_mut() {
            *t = zero();
        }
        for (i, &k) in self.actuated.iter().enumerate() {
            ws.tau[vb + k] = u[i];
        }
        let fext = self.contact.as_ref().map(|_| &ws.fext[..]);
        aba_from_kinematics(m, &mut ws.data, &ws.v, &ws.tau, fext)?;
        let ddq = &ws.data.ddq;
        let (dpos, dvel) = xdot.split_at_mut(nb + n);
        self.position_rates(pos, vel, Some(&root.rot), dpos);
        for (i, d) in dvel.iter_mut().enumerate() {
            *d = ddq[self.velocity_index_in_pinocchio(i)];
        }
        Ok(())
    }

    /// The position part of `x'`: `[theta', p', q_j'] = [E(theta)^{-1} omega_B, R v_B, q_j']`
    /// (`rot` = R(theta) if already computed).
    fn position_rates<S: Scalar>(&self, pos: &[S], vel: &[S], rot: Option<&M3<S>>, out: &mut [S]) {
        let nb = self.base_states();
        if nb > 0 {
            let omega = [vel[0], vel[1], vel[2]];
            out[..3].copy_from_slice(&euler_xyz_rates(pos[0], pos[1], pos[2], &omega));
            let r = match rot {
                Some(r) => *r,
                None => rotation_from_euler_xyz(pos[0], pos[1], pos[2]),
            };
            out[3..6].copy_from_slice(&mv3(&r, &[vel[3], vel[4], vel[5]]));
        }
        out[nb..].copy_from_slice(&vel[nb..]);
    }

    pub fn jacobian_workspace<T: Scalar>(&self) -> JacobianWorkspace<T> {
        let (nx, nv) = (self.nx(), self.model.nv());
        let zd = || Dual::new(zero::<T>(), zero::<T>());
        JacobianWorkspace {
            ws: self.workspace(),
            wsd: self.workspace(),
            m: vec![zero(); nv * nv],
            d2inv: vec![zero(); nv],
            neg_d2inv: vec![zero(); nv],
            id: vec![zero(); nv],
            acc: vec![zero(); nv],
            xd: vec![zd(); nx],
            ad: vec![zd(); nv],
            od: vec![zd(); nx],
        }
    }

    /// `f(x, u)` with `A_c = df/dx` and `B_c = df/du` (column-major, `nx x nx` and `nx x nu`, as
    /// nalgebra stores them) by the inverse-dynamics route of Carpentier and Mansard (RSS 2018):
    /// `a = M^{-1} (B u - ID(x, 0))`, `da/dx = -M^{-1} dID/dx (x, a)`, `da/du = M^{-1} B`, with
    /// `dID/dx` by forward-mode duals through RNEA (cheaper than through ABA) and `M` factored by
    /// [`super::ltl_in_place`] (no fill-in across branches). Written over the scalar so that the
    /// code generator can trace it whole (HyQ with snapped rotations: 43.7k traced operations
    /// against 60.1k for duals pushed through ABA, see the test
    /// `rnea_route_traces_and_is_smaller_than_duals_through_aba`); on `f64` it is a reference,
    /// not fast. It is [`Robot::eval_jacobian_rhs_with`] followed by the solves with `M` that the
    /// code generator leaves to an emitted kernel.
    pub fn eval_jacobians_with<T: Scalar>(
        &self,
        jw: &mut JacobianWorkspace<T>,
        x: &[T],
        u: &[T],
        f: &mut [T],
        a_c: &mut [T],
        b_c: &mut [T],
    ) -> Result<(), RbdError> {
        self.eval_jacobian_rhs_with(jw, x, u, f, a_c, b_c)?;
        let (nx, nv) = (self.nx(), self.model.nv());
        let npos = nx - nv;
        for col in a_c.chunks_exact_mut(nx).chain(b_c.chunks_exact_mut(nx)) {
            unit_solve(nv, &jw.m, &jw.neg_d2inv, &mut col[npos..]);
        }
        Ok(())
    }

    /// [`Robot::eval_jacobians_with`] up to the solves with the mass matrix: `f` is final, and so
    /// are the position rows of `A_c` and `B_c`; their velocity rows hold `dID/dx_j` and `-B e_k`,
    /// which solving with the unit-diagonal factor of `M` in the workspace (`unit_diagonal`) and
    /// the negated diagonal `-D^-2` maps to the Jacobian (see [`GenericModel::eval_jacobian_rhs`]).
    pub fn eval_jacobian_rhs_with<T: Scalar>(
        &self,
        jw: &mut JacobianWorkspace<T>,
        x: &[T],
        u: &[T],
        f: &mut [T],
        a_c: &mut [T],
        b_c: &mut [T],
    ) -> Result<(), RbdError> {
        let (nx, nu, nv) = (self.nx(), self.nu(), self.model.nv());
        Self::check_len("u", nu, u.len())?;
        Self::check_len("f", nx, f.len())?;
        Self::check_len("A_c", nx * nx, a_c.len())?;
        Self::check_len("B_c", nx * nu, b_c.len())?;
        let npos = nx - nv;
        let JacobianWorkspace {
            ws,
            wsd,
            m,
            d2inv,
            neg_d2inv,
            id,
            acc,
            xd,
            ad,
            od,
        } = jw;
        self.mass_matrix_with(ws, x, m)?;
        for a in acc.iter_mut() {
            *a = zero();
        }
        self.inverse_dynamics_with(ws, x, acc, id)?;
        super::linalg::ltl_in_place(nv, m)?;
        unit_diagonal(nv, m, d2inv);
        for (n, d) in neg_d2inv.iter_mut().zip(d2inv.iter()) {
            *n = -*d;
        }
        for i in 0..nv {
            acc[i] = -id[i];
        }
        for (k, &uk) in u.iter().enumerate() {
            let i = self.control_index_in_state(k);
            acc[i] += uk;
        }
        unit_solve(nv, m, d2inv, acc);
        let (pos, vel) = x.split_at(npos);
        self.position_rates(pos, vel, None, &mut f[..npos]);
        f[npos..].copy_from_slice(acc);
        for (i, a) in acc.iter().enumerate() {
            ad[i] = Dual::new(*a, zero());
        }
        for j in 0..nx {
            for (i, xi) in x.iter().enumerate() {
                xd[i] = Dual::new(*xi, c(if i == j { 1.0 } else { 0.0 }));
            }
            // Position rows: differentiate the kinematic rates directly.
            let (pd, vd) = xd.split_at(npos);
            self.position_rates(pd, vd, None, &mut od[..npos]);
            for i in 0..npos {
                a_c[j * nx + i] = od[i].eps;
            }
            // Velocity rows: dID/dx_j at a fixed (times -M^{-1} by the caller).
            self.inverse_dynamics_with(wsd, xd, ad, &mut od[..nv])?;
            for i in 0..nv {
                a_c[j * nx + npos + i] = od[i].eps;
            }
        }
        for k in 0..nu {
            let col = &mut b_c[k * nx..(k + 1) * nx];
            for v in col.iter_mut() {
                *v = zero();
            }
            col[npos + self.control_index_in_state(k)] = c(-1.0);
        }
        Ok(())
    }

    /// Inverse dynamics in the state's coordinates: the generalized force `ID(x, a) = M a + h(x)
    /// - J^T F_contact(x)` that gives the velocity-part derivative `a` (`nv`, ordered like the
    /// state's velocities `[omega_B, v_B, q_j']`), written to `out` in the same order (moment,
    /// force, joint torques). Forward dynamics is `a = M^{-1} (B u - ID(x, 0))`, so
    /// `da/dx = -M^{-1} dID/dx` at `a = f_v(x, u)` and `da/du = M^{-1} B` (Carpentier and Mansard
    /// 2018), with `B` placing control `k` at [`Robot::control_index_in_state`].
    pub fn inverse_dynamics_with<T: Scalar>(
        &self,
        ws: &mut RobotWorkspace<T>,
        x: &[T],
        a: &[T],
        out: &mut [T],
    ) -> Result<(), RbdError> {
        let nv = self.model.nv();
        Self::check_len("a", nv, a.len())?;
        Self::check_len("out", nv, out.len())?;
        self.prepare(ws, x, true)?;
        // ws.tau serves as Pinocchio-ordered acceleration.
        for (i, &ai) in a.iter().enumerate() {
            ws.tau[self.velocity_index_in_pinocchio(i)] = ai;
        }
        let fext = self.contact.as_ref().map(|_| &ws.fext[..]);
        super::algorithms::rnea_from_kinematics(&self.model, &mut ws.data, &ws.v, &ws.tau, fext)?;
        for (i, o) in out.iter_mut().enumerate() {
            *o = ws.data.tau[self.velocity_index_in_pinocchio(i)];
        }
        Ok(())
    }

    /// The mass matrix in the state's velocity coordinates (`nv x nv`, row-major).
    pub fn mass_matrix_with<T: Scalar>(
        &self,
        ws: &mut RobotWorkspace<T>,
        x: &[T],
        out: &mut [T],
    ) -> Result<(), RbdError> {
        let nv = self.model.nv();
        Self::check_len("out", nv * nv, out.len())?;
        self.prepare(ws, x, false)?;
        super::algorithms::crba_from_kinematics(&self.model, &mut ws.data)?;
        for i in 0..nv {
            let pi = self.velocity_index_in_pinocchio(i);
            for j in 0..nv {
                out[i * nv + j] =
                    ws.data.mass_matrix[pi * nv + self.velocity_index_in_pinocchio(j)];
            }
        }
        Ok(())
    }

    /// Pinocchio's `(q, v)` for a state `x` (quaternion from the Euler angles, base velocity
    /// linear first, joints in the model's order).
    pub fn state_to_pinocchio(&self, x: &[f64]) -> Result<(Vec<f64>, Vec<f64>), RbdError> {
        if x.len() != self.nx() {
            return Err(RbdError::Dimension {
                what: "x",
                expected: self.nx(),
                got: x.len(),
            });
        }
        let m = &self.model;
        let n = m.n_joints();
        let nb = self.base_states();
        let mut q = vec![0.0; m.nq()];
        let mut v = vec![0.0; m.nv()];
        let (qb, vb) = if m.is_floating() { (7, 6) } else { (0, 0) };
        if m.is_floating() {
            q[..3].copy_from_slice(&x[3..6]);
            q[3..7].copy_from_slice(&quaternion_from_euler_xyz(x[0], x[1], x[2]));
            v[..3].copy_from_slice(&x[nb + n + 3..nb + n + 6]);
            v[3..6].copy_from_slice(&x[nb + n..nb + n + 3]);
        }
        for (s, &k) in self.state_joints.iter().enumerate() {
            q[qb + k] = x[nb + s];
            v[vb + k] = x[2 * nb + n + s];
        }
        Ok((q, v))
    }
}

impl GenericModel for Robot {
    fn name(&self) -> &str {
        &self.name
    }
    fn nx(&self) -> usize {
        2 * (self.base_states() + self.model.n_joints())
    }
    fn nu(&self) -> usize {
        self.actuated.len()
    }
    /// x = (q, v) with q' = v, or for a floating base q' = G(q) v: the rows above the velocity rows
    /// (those of the deferred solve).
    fn positions(&self) -> usize {
        self.nx() - self.model.nv()
    }
    /// Allocates a workspace per call (the trait is generic over the scalar, so none can be kept);
    /// hot `f64` loops use [`Robot::eval_with`]. A dimension mismatch (a caller bug) is logged and
    /// leaves `xdot` as NaN.
    fn eval<T: Scalar>(&self, x: &[T], u: &[T], xdot: &mut [T]) {
        let mut ws = self.workspace::<T>();
        if let Err(e) = self.eval_with(&mut ws, x, u, xdot) {
            log::error!("{}: {e}", self.name);
            for v in xdot.iter_mut() {
                *v = c(f64::NAN);
            }
        }
    }
    /// The inverse-dynamics route, [`Robot::eval_jacobians_with`] (fewer traced operations than
    /// duals through ABA). A dimension mismatch is logged and leaves NaN.
    fn eval_jacobians<T: Scalar>(
        &self,
        x: &[T],
        u: &[T],
        xdot: &mut [T],
        a_c: &mut [T],
        b_c: &mut [T],
    ) -> bool {
        let mut jw = self.jacobian_workspace::<T>();
        if let Err(e) = self.eval_jacobians_with(&mut jw, x, u, xdot, a_c, b_c) {
            log::error!("{}: {e}", self.name);
            for v in xdot.iter_mut().chain(a_c.iter_mut()).chain(b_c.iter_mut()) {
                *v = c(f64::NAN);
            }
        }
        true
    }
    /// The mass-matrix solves of [`Robot::eval_jacobians_with`], at the velocity rows.
    fn deferred_solve(&self) -> Option<crate::DeferredSolve> {
        Some(crate::DeferredSolve {
            n: self.model.nv(),
            row: self.positions(),
        })
    }
    /// [`Robot::eval_jacobian_rhs_with`], with the factor packed as [`crate::DeferredSolve`] says.
    /// A dimension mismatch is logged and leaves NaN.
    fn eval_jacobian_rhs<T: Scalar>(
        &self,
        x: &[T],
        u: &[T],
        xdot: &mut [T],
        a_c: &mut [T],
        b_c: &mut [T],
        factor: &mut [T],
    ) -> bool {
        let nv = self.model.nv();
        let mut jw = self.jacobian_workspace::<T>();
        let packed = nv * (nv + 1) / 2;
        let result = Self::check_len("factor", packed, factor.len())
            .and_then(|()| self.eval_jacobian_rhs_with(&mut jw, x, u, xdot, a_c, b_c));
        match result {
            Ok(()) => {
                for i in 0..nv {
                    for j in 0..i {
                        factor[crate::DeferredSolve::u_index(i, j)] = jw.m[i * nv + j];
                    }
                    factor[packed - nv + i] = jw.neg_d2inv[i];
                }
            }
            Err(e) => {
                log::error!("{}: {e}", self.name);
                let all = xdot.iter_mut().chain(a_c.iter_mut()).chain(b_c.iter_mut());
                for v in all.chain(factor.iter_mut()) {
                    *v = c(f64::NAN);
                }
            }
        }
        true
    }
}

/// `R = Rx(a) Ry(b) Rz(c)`, kindr's `EulerAnglesXyz` (ct's base orientation).
pub fn rotation_from_euler_xyz<T: Scalar>(a: T, b: T, cz: T) -> M3<T> {
    let (sa, ca) = a.sin_cos();
    let (sb, cb) = b.sin_cos();
    let (sc, cc) = cz.sin_cos();
    [
        [cb * cc, -(cb * sc), sb],
        [sa * sb * cc + ca * sc, ca * cc - sa * sb * sc, -(sa * cb)],
        [sa * sc - ca * sb * cc, ca * sb * sc + sa * cc, ca * cb],
    ]
}

/// Euler-angle rates from the body angular velocity for `R = Rx(a) Ry(b) Rz(c)`
/// (`omega_B = [cb cc, sc, 0; -cb sc, cc, 0; sb, 0, 1] [a', b', c']`, inverted); singular at
/// `cos b = 0`.
pub fn euler_xyz_rates<T: Scalar>(_a: T, b: T, cz: T, omega: &[T; 3]) -> [T; 3] {
    let (sb, cb) = b.sin_cos();
    let (sc, cc) = cz.sin_cos();
    let ad = (cc * omega[0] - sc * omega[1]) / cb;
    let bd = sc * omega[0] + cc * omega[1];
    let cd = omega[2] - sb * ad;
    [ad, bd, cd]
}

/// Pinocchio's quaternion `(x, y, z, w)` of `Rx(a) Ry(b) Rz(c)`: `qx(a) ⊗ qy(b) ⊗ qz(c)`.
pub fn quaternion_from_euler_xyz(a: f64, b: f64, cz: f64) -> [f64; 4] {
    let (sa, ca) = (a / 2.0).sin_cos();
    let (sb, cb) = (b / 2.0).sin_cos();
    let (sc, cc) = (cz / 2.0).sin_cos();
    // qx qy = (w, x, y, z) = (ca cb, sa cb, ca sb, sa sb)
    let (w1, x1, y1, z1) = (ca * cb, sa * cb, ca * sb, sa * sb);
    // (w1, v1) ⊗ (cc, (0, 0, sc))
    let w = w1 * cc - z1 * sc;
    let x = x1 * cc + y1 * sc;
    let y = y1 * cc - x1 * sc;
    let z = z1 * cc + w1 * sc;
    [x, y, z, w]
}

/// Rescales the factor of [`super::ltl_in_place`] (`M = L^T L`, lower triangle of row-major `l`) to
/// unit diagonal: `M = U^T D^2 U` with `U = D^-1 L`, `D = diag(L)` (rows scaled, no fill-in), and
/// writes `D^-2` to `d2inv`. [`unit_solve`] then multiplies by the diagonal once per row instead of
/// twice: the Jacobian route solves with `M` for every column of A_c and B_c (HyQ: 48 right-hand
/// sides), and each multiplication saved is one statement of the emitted code. `U`'s diagonal is
/// implied, not written.
fn unit_diagonal<T: Scalar>(n: usize, l: &mut [T], d2inv: &mut [T]) {
    for i in 0..n {
        let r = l[i * n + i].recip();
        d2inv[i] = r * r;
        for j in 0..i {
            l[i * n + j] *= r;
        }
    }
}

/// Solves `U^T D^2 U x = b` in place with the factor from [`unit_diagonal`].
fn unit_solve<T: Scalar>(n: usize, u: &[T], d2inv: &[T], b: &mut [T]) {
    // U^T y = b, from the last unknown up.
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in (i + 1)..n {
            s -= u[k * n + i] * b[k];
        }
        b[i] = s;
    }
    for (bi, d) in b.iter_mut().zip(d2inv) {
        *bi *= *d;
    }
    // U x = D^-2 y, from the first unknown down.
    for i in 0..n {
        let mut s = b[i];
        for j in 0..i {
            s -= u[i * n + j] * b[j];
        }
        b[i] = s;
    }
}
