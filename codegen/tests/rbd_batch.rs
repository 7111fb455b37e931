//! The batch evaluation behind `gnms dynamics`: joint reordering, contact, RNEA at the ABA
//! accelerations, and errors naming the bad row.

use gnms_codegen::rbd::{
    aba, crba, evaluate_cases, ContactModel, ContactParams, Data, DynamicsInput, Model, Root,
};
use std::path::PathBuf;

fn hyq() -> Model {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models");
    Model::from_urdf_file(d.join("hyq.urdf"), Root::Floating).unwrap()
}

fn case() -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let quat = [0.1f64, -0.2, 0.3, 0.9];
    let n = quat.iter().map(|x| x * x).sum::<f64>().sqrt();
    let mut q = vec![0.1, 0.2, 0.55];
    q.extend(quat.iter().map(|x| x / n));
    q.extend((0..12).map(|i| 0.6 * ((i as f64) * 1.1).sin()));
    let v: Vec<f64> = (0..18).map(|i| 0.5 * ((i as f64) * 0.7).cos()).collect();
    let mut tau: Vec<f64> = (0..18).map(|i| 8.0 * ((i as f64) * 0.3).sin()).collect();
    tau[..6].iter_mut().for_each(|t| *t = 0.0);
    (q, v, tau)
}

#[test]
fn default_order_matches_the_algorithms_and_rnea_gives_back_tau() {
    let m = hyq();
    let (q, v, tau) = case();
    let input = DynamicsInput {
        q: vec![q.clone()],
        v: vec![v.clone()],
        tau: vec![tau.clone()],
        joint_names: None,
    };
    let out = evaluate_cases(&m, None, &input).unwrap();
    assert_eq!(out.joint_names, m.joint_names());
    let mut data = Data::<f64>::new(&m);
    assert_eq!(out.ddq[0], aba(&m, &mut data, &q, &v, &tau).unwrap());
    let mm = crba(&m, &mut data, &q).unwrap();
    for i in 0..18 {
        assert_eq!(out.mass_matrix[0][i], mm[i * 18..(i + 1) * 18]);
        assert!((out.rnea[0][i] - tau[i]).abs() < 1e-9);
    }
}

#[test]
fn another_joint_order_permutes_inputs_and_outputs_alike() {
    let m = hyq();
    let contact = ContactModel::new(
        &m,
        ContactParams {
            frames: ["lf_foot", "rf_foot", "lh_foot", "rh_foot"]
                .map(String::from)
                .to_vec(),
            k: 5000.0,
            d: 1000.0,
            alpha: 100.0,
            alpha_n: 100.0,
            z_offset: -0.02,
            smoothing: gnms_codegen::rbd::Smoothing::Sigmoid,
        },
    )
    .unwrap();
    let (q, v, tau) = case();
    let base = evaluate_cases(
        &m,
        Some(&contact),
        &DynamicsInput {
            q: vec![q.clone()],
            v: vec![v.clone()],
            tau: vec![tau.clone()],
            joint_names: None,
        },
    )
    .unwrap();
    // ct's leg order LF, RF, LH, RH: caller joint s is model joint perm[s].
    let perm: Vec<usize> = [0, 1, 2, 6, 7, 8, 3, 4, 5, 9, 10, 11].to_vec();
    let names: Vec<String> = perm.iter().map(|&k| base.joint_names[k].clone()).collect();
    let pick = |x: &[f64], off: usize| -> Vec<f64> {
        let mut y = x[..off].to_vec();
        y.extend(perm.iter().map(|&k| x[off + k]));
        y
    };
    let out = evaluate_cases(
        &m,
        Some(&contact),
        &DynamicsInput {
            q: vec![pick(&q, 7)],
            v: vec![pick(&v, 6)],
            tau: vec![pick(&tau, 6)],
            joint_names: Some(names.clone()),
        },
    )
    .unwrap();
    assert_eq!(out.joint_names, names);
    assert_eq!(out.ddq[0], pick(&base.ddq[0], 6));
    assert_eq!(out.rnea[0], pick(&base.rnea[0], 6));
    let idx: Vec<usize> = (0..6).chain(perm.iter().map(|k| k + 6)).collect();
    for i in 0..18 {
        for j in 0..18 {
            assert_eq!(
                out.mass_matrix[0][i][j],
                base.mass_matrix[0][idx[i]][idx[j]]
            );
        }
    }
    // Contact changes the accelerations and RNEA (with the same forces) still gives back tau.
    let free = evaluate_cases(
        &m,
        None,
        &DynamicsInput {
            q: vec![q.clone()],
            v: vec![v.clone()],
            tau: vec![tau.clone()],
            joint_names: None,
        },
    )
    .unwrap();
    assert!(free.ddq[0] != base.ddq[0]);
    let scale = base.rnea[0].iter().fold(1.0f64, |a, x| a.max(x.abs()));
    for (r, t) in base.rnea[0].iter().zip(&tau) {
        assert!((r - t).abs() < 1e-9 * scale);
    }
}

#[test]
fn bad_rows_and_names_are_errors_naming_them() {
    let m = hyq();
    let (q, v, tau) = case();
    let mut short = q.clone();
    short.pop();
    let run = |q: Vec<f64>, names: Option<Vec<String>>| {
        evaluate_cases(
            &m,
            None,
            &DynamicsInput {
                q: vec![case().0, q],
                v: vec![v.clone(), v.clone()],
                tau: vec![tau.clone(), tau.clone()],
                joint_names: names,
            },
        )
        .unwrap_err()
        .to_string()
    };
    let e = run(short, None);
    assert!(e.contains("q[1]") && e.contains("19"), "{e}");
    let mut nan = q.clone();
    nan[9] = f64::NAN;
    assert!(run(nan, None).contains("q[1][9]"));
    let mut names: Vec<String> = m.joint_names().iter().map(|s| s.to_string()).collect();
    names[4] = "lh_toe_joint".into();
    assert!(run(q.clone(), Some(names)).contains("lh_toe_joint"));
}
