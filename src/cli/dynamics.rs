//! `gnms dynamics`: the generic f64 rigid-body dynamics of a URDF or model file for states and
//! torques given in JSON, in Pinocchio's conventions, so that anyone can compare with another
//! library on their own robot.

use std::path::{Path, PathBuf};

use clap::Args;
use gnms_codegen::rbd::{
    aba_with_forces, crba, kinematics, rnea_with_forces, rotation_from_quaternion, ContactModel,
    ContactParams, Data, Force, Model, RbdError, RobotConfig, Root, Transform,
};
use serde::{Deserialize, Serialize};

use super::CliResult;

/// Evaluate forward dynamics (ABA), the mass matrix (CRBA) and inverse dynamics (RNEA).
///
/// Input JSON: {"q": [[...]], "v": [[...]], "tau": [[...]], "joint_names": [...]?}, one row per
/// case. Floating root (Pinocchio free flyer): q = [base position (world), quaternion x, y, z, w,
/// joints], v = [base linear, base angular velocity (body frame), joints], tau likewise (zero on the
/// base for an unactuated base). Output: {"joint_names", "ddq", "mass_matrix", "rnea"} where rnea is
/// RNEA at (q, v, a = ddq), contact forces included, so it reproduces tau. `joint_names` (input and
/// output) is the order of the joint coordinates; default Pinocchio's (depth first, siblings by
/// joint name).
#[derive(Args)]
pub struct DynamicsArgs {
    /// A URDF file, a model file (TOML, schema in codegen/src/rbd/mod.rs) or the name of a model in
    /// ./models (e.g. `hyq` for models/hyq.toml).
    pub model: String,
    /// Attach the URDF's root link with a free-flyer joint (model files say it themselves).
    #[arg(long)]
    pub floating: bool,
    /// Add the soft ground contact of this file's [contact] section (may be the model file).
    #[arg(long, value_name = "FILE.toml")]
    pub contact: Option<PathBuf>,
    /// States and torques.
    #[arg(long, value_name = "FILE.json")]
    pub input: PathBuf,
    /// Where to write the result (`-` or absent: standard output).
    #[arg(long, value_name = "PATH|-")]
    pub json: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Input {
    q: Vec<Vec<f64>>,
    v: Vec<Vec<f64>>,
    tau: Vec<Vec<f64>>,
    #[serde(default)]
    joint_names: Option<Vec<String>>,
}

#[derive(Serialize)]
struct Output {
    joint_names: Vec<String>,
    ddq: Vec<Vec<f64>>,
    mass_matrix: Vec<Vec<Vec<f64>>>,
    rnea: Vec<Vec<f64>>,
}

fn read_model(args: &DynamicsArgs) -> Result<Model, Box<dyn std::error::Error>> {
    let given = Path::new(&args.model);
    let path = if given.exists() {
        given.to_path_buf()
    } else if given.extension().is_none() {
        Path::new("models").join(format!("{}.toml", args.model))
    } else {
        return Err(format!("{}: no such file", args.model).into());
    };
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    match ext {
        "urdf" | "xml" => {
            let root = if args.floating {
                Root::Floating
            } else {
                Root::Fixed
            };
            Ok(Model::from_urdf_file(&path, root)?)
        }
        "toml" => {
            let text =
                std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
            let cfg = RobotConfig::from_toml_str(&text)
                .map_err(|e| format!("{}: {e}", path.display()))?;
            let root = if args.floating {
                Root::Floating
            } else {
                cfg.robot.root
            };
            let dir = path.parent().unwrap_or(Path::new("."));
            let model = Model::from_urdf_file(dir.join(&cfg.robot.urdf), root)?;
            Ok(match cfg.robot.gravity {
                Some(g) => model.with_gravity(g),
                None => model,
            })
        }
        _ => Err(format!(
            "{}: expected a .urdf or .toml file, or a model name in ./models",
            path.display()
        )
        .into()),
    }
}

fn read_contact(model: &Model, path: &Path) -> Result<ContactModel, Box<dyn std::error::Error>> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let params = ContactParams::from_toml_section(&text)
        .map_err(|e| format!("{}: {e}", path.display()))?
        .ok_or_else(|| format!("{}: no [contact] section", path.display()))?;
    Ok(ContactModel::new(model, params)?)
}

/// Maps between the caller's joint order and the model's: `perm[s]` is the model joint index of
/// the caller's joint `s`.
fn permutation(model: &Model, names: Option<&[String]>) -> Result<Vec<usize>, RbdError> {
    match names {
        None => Ok((0..model.n_joints()).collect()),
        Some(names) => {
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
                    return Err(RbdError::Config(format!("joint_names: '{n}' listed twice")));
                }
                seen[k] = true;
                perm.push(k);
            }
            Ok(perm)
        }
    }
}

/// Index in the model's vector of the caller's coordinate `i` (base coordinates first, unchanged).
fn model_index(perm: &[usize], base: usize, i: usize) -> usize {
    if i < base {
        i
    } else {
        base + perm[i - base]
    }
}

pub fn run(args: DynamicsArgs) -> CliResult {
    let model = read_model(&args)?;
    let contact = match &args.contact {
        Some(p) => Some(read_contact(&model, p)?),
        None => None,
    };
    let text = std::fs::read_to_string(&args.input)
        .map_err(|e| format!("{}: {e}", args.input.display()))?;
    let input: Input =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", args.input.display()))?;
    let rows = input.q.len();
    if input.v.len() != rows || input.tau.len() != rows {
        return Err(format!(
            "q, v and tau must have as many rows: {}, {}, {}",
            rows,
            input.v.len(),
            input.tau.len()
        )
        .into());
    }
    let perm = permutation(&model, input.joint_names.as_deref())?;
    let (nq, nv) = (model.nq(), model.nv());
    let (qb, vb) = if model.is_floating() { (7, 6) } else { (0, 0) };
    let names = model.joint_names();
    let mut out = Output {
        joint_names: perm.iter().map(|&k| names[k].to_string()).collect(),
        ddq: Vec::with_capacity(rows),
        mass_matrix: Vec::with_capacity(rows),
        rnea: Vec::with_capacity(rows),
    };
    let mut data = Data::<f64>::new(&model);
    let mut fext = vec![Force::zero(); model.bodies.len()];
    let (mut q, mut v, mut tau) = (vec![0.0; nq], vec![0.0; nv], vec![0.0; nv]);
    for r in 0..rows {
        for (what, row, n) in [
            ("q", &input.q[r], nq),
            ("v", &input.v[r], nv),
            ("tau", &input.tau[r], nv),
        ] {
            if row.len() != n {
                let root = if model.is_floating() {
                    "floating root: 7 + joints for q, 6 + joints for v and tau"
                } else {
                    "fixed root (--floating attaches a free flyer)"
                };
                return Err(format!(
                    "{what}[{r}]: expected {n} values ({root}), got {}",
                    row.len()
                )
                .into());
            }
            if let Some(i) = row.iter().position(|x| !x.is_finite()) {
                return Err(format!("{what}[{r}][{i}] is not a finite number").into());
            }
        }
        for i in 0..nq {
            q[model_index(&perm, qb, i)] = input.q[r][i];
        }
        for i in 0..nv {
            v[model_index(&perm, vb, i)] = input.v[r][i];
            tau[model_index(&perm, vb, i)] = input.tau[r][i];
        }
        if model.is_floating() && q[3..7].iter().all(|&x| x == 0.0) {
            return Err(format!("q[{r}]: the base quaternion is zero").into());
        }
        // Contact forces need the kinematics of (q, v) first.
        let root = if model.is_floating() {
            Transform {
                rot: rotation_from_quaternion(q[3], q[4], q[5], q[6]),
                pos: [q[0], q[1], q[2]],
            }
        } else {
            Transform::identity()
        };
        kinematics(&model, &mut data, &root, &q[qb..], Some(&v))?;
        match &contact {
            Some(c) => c.body_forces(&model, &data, &mut fext)?,
            None => fext.iter_mut().for_each(|f| *f = Force::zero()),
        }
        let ddq = aba_with_forces(&model, &mut data, &q, &v, &tau, &fext)?.to_vec();
        let back = rnea_with_forces(&model, &mut data, &q, &v, &ddq, &fext)?.to_vec();
        let m = crba(&model, &mut data, &q)?.to_vec();
        let reorder =
            |x: &[f64]| -> Vec<f64> { (0..nv).map(|i| x[model_index(&perm, vb, i)]).collect() };
        out.ddq.push(reorder(&ddq));
        out.rnea.push(reorder(&back));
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
    let json = serde_json::to_string_pretty(&out)?;
    match args.json.as_deref() {
        None | Some("-") => println!("{json}"),
        Some(path) => std::fs::write(path, json + "\n").map_err(|e| format!("{path}: {e}"))?,
    }
    Ok(())
}
