//! Emission with fused multiply-adds: products feeding an add or subtract become `madd` calls,
//! negations fold into the operation that reads them, divisions become products with one reciprocal
//! per divisor, and functions that fuse are emitted as a portable and an FMA instance with a run-time
//! choice between them. (That the instances compute the same numbers is checked on the compiled
//! models in `generated/tests/fma.rs`.)

use gnms_codegen::{Builder, GenericModel, Scalar};

/// x0' = u - x0 x1, x1' = -x0 * 3 + x1 / x0 + 2 / x0: a subtracted product, a negated operand of
/// a product with a constant, and two divisions by the same value.
struct Signs;
impl GenericModel for Signs {
    fn name(&self) -> &str {
        "signs"
    }
    fn nx(&self) -> usize {
        2
    }
    fn nu(&self) -> usize {
        1
    }
    fn eval<T: Scalar>(&self, x: &[T], u: &[T], xdot: &mut [T]) {
        xdot[0] = u[0] - x[0] * x[1];
        xdot[1] = -x[0] * 3.0 + x[1] / x[0] + T::from(2.0) / x[0];
    }
}

/// x' = x + u: nothing to fuse.
struct Sum;
impl GenericModel for Sum {
    fn name(&self) -> &str {
        "sum"
    }
    fn nx(&self) -> usize {
        1
    }
    fn nu(&self) -> usize {
        1
    }
    fn eval<T: Scalar>(&self, x: &[T], u: &[T], xdot: &mut [T]) {
        xdot[0] = x[0] + u[0];
    }
}

/// The body of `fn name<const FMA: bool>(...)` in `text` (up to the next item).
fn body<'a>(text: &'a str, name: &str) -> &'a str {
    let start = text
        .find(&format!("fn {name}<const FMA: bool>("))
        .unwrap_or_else(|| panic!("no generic {name} in\n{text}"));
    let rest = &text[start..];
    let end = rest[1..].find("\n///").map_or(rest.len(), |e| e + 1);
    &rest[..end]
}

#[test]
fn functions_that_fuse_get_two_instances_and_a_run_time_choice() {
    let g = Builder::new().model(Signs).render().unwrap();
    let text = &g[0].contents;
    for item in [
        "use ::gnms_solver::kernels::madd;",
        "use ::gnms_solver::kernels::fma_available;",
        "pub fn f_plain(",
        "pub fn f_jac_plain(",
        "#[target_feature(enable = \"avx2,fma\")]\n",
        "if fma_available() {",
        "f_with::<false>(",
        "f_with::<true>(",
    ] {
        assert!(text.contains(item), "missing {item:?} in\n{text}");
    }
    let f = body(text, "f_with");
    // u - x0 x1 is one multiply-add with the product negated; -x0 * 3 is x0 * -3 (no negation
    // statement); x1 / x0 and 2 / x0 share one reciprocal.
    assert!(f.contains("madd::<FMA>(-x[0], x[1], u[0])"), "{f}");
    assert!(!f.contains("= -x[0];"), "{f}");
    assert!(f.contains("-3.0f64"), "{f}");
    assert_eq!(f.matches(".recip()").count(), 1, "{f}");
    assert!(!f.contains(" / "), "{f}");
    let r = &g[0].report;
    assert!(r.fused_f_jac > 0 && r.statements_f_jac < r.ops_f_jac, "{r:?}");
}

#[test]
fn functions_without_multiply_adds_stay_single() {
    let g = Builder::new().model(Sum).render().unwrap();
    let text = &g[0].contents;
    assert!(text.contains("pub fn f("), "{text}");
    for absent in ["madd", "fma_available", "_plain", "target_feature"] {
        assert!(!text.contains(absent), "{absent:?} in\n{text}");
    }
    assert_eq!(g[0].report.fused_f_jac, 0);
}
