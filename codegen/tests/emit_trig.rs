//! Emission of sines and cosines: those of inputs come from one `sin_cos` call at the start of each
//! entry (a statement reads `sin[k]` or `cos[k]` of the `angles` array, in input order), in split
//! code too; those of computed values stay method calls. (That the numbers agree with std is
//! checked by `gnms_solver`'s tests of `sin_cos` and on the compiled shipped models.)

use gnms_codegen::{Builder, GenericModel, Scalar};

/// x0' = sin x2 cos u0 + sin x1, x1' = sin(x0 x1), x2' = x0: sines of two states, the cosine
/// of a control, and the sine of a product.
struct Trig;
impl GenericModel for Trig {
    fn name(&self) -> &str {
        "trig"
    }
    fn nx(&self) -> usize {
        3
    }
    fn nu(&self) -> usize {
        1
    }
    fn eval<T: Scalar>(&self, x: &[T], u: &[T], xdot: &mut [T]) {
        xdot[0] = x[2].sin() * u[0].cos() + x[1].sin();
        xdot[1] = (x[0] * x[1]).sin();
        xdot[2] = x[0];
    }
}

/// x' = x u: no sine at all.
struct Product;
impl GenericModel for Product {
    fn name(&self) -> &str {
        "product"
    }
    fn nx(&self) -> usize {
        1
    }
    fn nu(&self) -> usize {
        1
    }
    fn eval<T: Scalar>(&self, x: &[T], u: &[T], xdot: &mut [T]) {
        xdot[0] = x[0] * u[0];
    }
}

#[test]
fn sines_and_cosines_of_inputs_come_from_one_batched_call() {
    let g = Builder::new().model(Trig).render().unwrap();
    let text = &g[0].contents;
    assert!(
        text.contains("use ::gnms_solver::kernels::sin_cos;"),
        "{text}"
    );
    // Once in each function (f, f_jac and, here, a separate jac), always the same inputs.
    let calls = text.matches("sin_cos::<").count();
    assert!(calls >= 2, "{text}");
    assert_eq!(text.matches("let angles = [").count(), calls, "{text}");
    assert_eq!(
        text.matches("let angles = [x[1], x[2], u[0]];").count(),
        calls,
        "{text}"
    );
    assert!(text.contains("sin_cos::<FMA, 3>(&angles);"), "{text}");
    assert!(
        text.contains("= sin[0];") && text.contains("= sin[1];"),
        "{text}"
    );
    assert!(text.contains("= cos[2];"), "{text}");
    for call in ["x[1].sin()", "x[2].sin()", "u[0].cos()"] {
        assert!(!text.contains(call), "{call} in\n{text}");
    }
    // The sine of a computed value, and its derivative's cosine, stay method calls.
    assert!(text.contains(".sin()") && text.contains(".cos()"), "{text}");
}

#[test]
fn split_functions_compute_the_batch_in_each_entry_and_hand_it_to_the_pieces() {
    let g = Builder::new().model(Trig).split(2).render().unwrap();
    let text = &g[0].contents;
    assert!(text.contains("sin_cos::<false, 3>(&angles);"), "{text}");
    assert!(text.contains("sin_cos::<true, 3>(&angles);"), "{text}");
    assert!(
        text.contains("sin: &[f64; 3]") && text.contains("cos: &[f64; 3]"),
        "{text}"
    );
    assert!(
        text.contains("(x, &sin, &cos") || text.contains("(&sin, &cos"),
        "{text}"
    );
}

#[test]
fn models_without_sines_of_inputs_import_nothing_for_them() {
    let g = Builder::new().model(Product).render().unwrap();
    assert!(!g[0].contents.contains("sin_cos"), "{}", g[0].contents);
}
