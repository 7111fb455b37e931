//! Many cases at once in Pinocchio's conventions, for `gnms dynamics`: the part of the command
//! that is worth testing (joint reordering, contact, consistency of ABA and RNEA) lives here, the
//! command itself only reads and writes files.

use serde::{Deserialize, Serialize};

use super::algorithms::{
    aba_from_kinematics, crba_from_kinematics, kinematics, rnea_from_kinematics,
    rotation_from_quaternion, Data,
};
use super::contact::ContactModel;
use super::model::Model;
use super::spatial::{Force, Transform};
use super::RbdError;

/// `{"q": [[...]], "v": [[...]], "tau": [[...]], "joint_names": [...]?}`, one row per case.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DynamicsInput {
    pub q: Vec<Vec<f64>>,
    pub v: Vec<Vec<f64>>,
    pub tau: Vec<Vec<f64>>,
    /// Order of the joint coordinates in every array (default: the model's, Pinocchio's).
    #[serde(default)]
    pub joint_names: Option<Vec<String>>,
}

/// ABA accelerations, CRBA mass matrix and RNEA at `a = ddq` (which gives back `tau`).
#[derive(Clone, Debug, Serialize)]
pub struct DynamicsOutput {
    pub joint_names: Vec<String>,
    pub ddq: Vec<Vec<f64>>,
    pub mass_matrix: Vec<Vec<Vec<f64>>>,
    pub rnea: Vec<Vec<f64>>,
}

/// `perm[s]` is the model's index of the caller's joint `s`.
fn permutation(model: &Model, names: Option<&[String]>) -> Result<Vec<usize>, RbdError> {
    let Some(names) = names else {
        return Ok((0..model.n_joints()).collect());
    };
    if names.len() != model.n_joints() {
        return Err(RbdError::Dimension {
            what: "joint_names",
            expected: model.n_joints(),
            got: names.len(),
        });
    }
    let mut seen = vec![false; model.n_joints()];
    let mut perm = Vec::with_capacity(names.len());
    for n in names {
        let k = model.joint_index(n)?;
        if seen[k] {
            return Err(RbdError::Input(format!("joint_names: '{n}' listed twice")));
        }
        seen[k] = true;
        perm.push(k);
    }
    Ok(perm)
}

/// Index in the model's vector of the caller's coordinate `i` (base coordinates first, unchanged).
fn model_index(perm: &[usize], base: usize, i: usize) -> usize {
    if i < base {
        i
    } else {
        base + perm[i - base]
    }
}

/// Evaluates every case; `contact` adds the soft ground forces (as external forces, in ABA and
/// in RNEA alike).
pub fn evaluate_cases(
    model: &Model,
    contact: Option<&ContactModel>,
    input: &DynamicsInput,
) -> Result<DynamicsOutput, RbdError> {
    let rows = input.q.len();
    if input.v.len() != rows || input.tau.len() != rows {
        return Err(RbdError::Input(format!(
            "q, v and tau must have as many rows: {}, {}, {}",
            rows,
            input.v.len(),
            input.tau.len()
        )));
    }
    let perm = permutation(model, input.joint_names.as_deref())?;
    let (nq, nv) = (model.nq(), model.nv());
    let (qb, vb) = if model.is_floating() { (7, 6) } else { (0, 0) };
    let names = model.joint_names();
    let mut out = DynamicsOutput {
        joint_names: perm.iter().map(|&k| names[k].to_string()).collect(),
        ddq: Vec::with_capacity(rows),
        mass_matrix: Vec::with_capacity(rows),
        rnea: Vec::with_capacity(rows),
    };
    let mut data = Data::<f64>::new(model);
    let mut fext = vec![Force::zero(); model.bodies.len()];
    let (mut q, mut v, mut tau) = (vec![0.0; nq], vec![0.0; nv], vec![0.0; nv]);
    let root_kind = if model.is_floating() {
        "floating root: 7 + joints for q, 6 + joints for v and tau"
    } else {
        "fixed root"
    };
    for r in 0..rows {
        for (what, row, n) in [
            ("q", &input.q[r], nq),
            ("v", &input.v[r], nv),
            ("tau", &input.tau[r], nv),
        ] {
            if row.len() != n {
                return Err(RbdError::Input(format!(
                    "{what}[{r}]: expected {n} values ({root_kind}), got {}",
                    row.len()
                )));
            }
            if let Some(i) = row.iter().position(|x| !x.is_finite()) {
                return Err(RbdError::Input(format!("{what}[{r}][{i}] is not finite")));
            }
        }
        for i in 0..nq {
            q[model_index(&perm, qb, i)] = input.q[r][i];
        }
        for i in 0..nv {
            v[model_index(&perm, vb, i)] = input.v[r][i];
            tau[model_index(&perm, vb, i)] = input.tau[r][i];
        }
        let root = if model.is_floating() {
            if q[3..7].iter().all(|&x| x == 0.0) {
                return Err(RbdError::Input(format!(
                    "q[{r}]: the base quaternion is zero"
                )));
            }
            Transform {
                rot: rotation_from_quaternion(q[3], q[4], q[5], q[6]),
                pos: [q[0], q[1], q[2]],
            }
        } else {
            Transform::identity()
        };
        kinematics(model, &mut data, &root, &q[qb..], Some(&v))?;
        match contact {
            Some(c) => c.body_forces(model, &data, &mut fext)?,
            None => fext.iter_mut().for_each(|f| *f = Force::zero()),
        }
        aba_from_kinematics(model, &mut data, &v, &tau, Some(&fext))?;
        let ddq = data.ddq.clone();
        rnea_from_kinematics(model, &mut data, &v, &ddq, Some(&fext))?;
        crba_from_kinematics(model, &mut data)?;
        let reorder =
            |x: &[f64]| -> Vec<f64> { (0..nv).map(|i| x[model_index(&perm, vb, i)]).collect() };
        out.ddq.push(reorder(&ddq));
        out.rnea.push(reorder(&data.tau));
        let m = &data.mass_matrix;
        out.mass_matrix.push(
            (0..nv)
                .map(|i| {
                    let mi = model_index(&perm, vb, i);
                    (0..nv)
                        .map(|j| m[mi * nv + model_index(&perm, vb, j)])
                        .collect()
                })
                .collect(),
        );
    }
    Ok(out)
}
