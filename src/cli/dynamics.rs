//! `gnms dynamics`: the generic f64 rigid-body dynamics of a URDF or model file for states and
//! torques given in JSON, in Pinocchio's conventions, so that anyone can compare with another
//! library on their own robot.

use std::path::{Path, PathBuf};

use clap::Args;
use gnms_codegen::rbd::{
    evaluate_cases, ContactModel, ContactParams, DynamicsInput, Model, RobotConfig, Root,
};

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

pub fn run(args: DynamicsArgs) -> CliResult {
    let model = read_model(&args)?;
    let contact = match &args.contact {
        Some(p) => Some(read_contact(&model, p)?),
        None => None,
    };
    let text = std::fs::read_to_string(&args.input)
        .map_err(|e| format!("{}: {e}", args.input.display()))?;
    let input: DynamicsInput =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", args.input.display()))?;
    let out = evaluate_cases(&model, contact.as_ref(), &input)
        .map_err(|e| format!("{}: {e}", args.input.display()))?;
    let json = serde_json::to_string_pretty(&out)?;
    match args.json.as_deref() {
        None | Some("-") => println!("{json}"),
        Some(path) => std::fs::write(path, json + "\n").map_err(|e| format!("{path}: {e}"))?,
    }
    Ok(())
}
