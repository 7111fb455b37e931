//! A model under another name: the same dynamics generated twice with different options (the
//! split-code test model `cartpole_split`), or a URDF model named after its use.

use crate::{GenericModel, Scalar};

/// `model` with `name()` replaced.
#[derive(Debug, Clone, PartialEq)]
pub struct Named<M> {
    pub name: String,
    pub model: M,
}

impl<M> Named<M> {
    pub fn new(name: impl Into<String>, model: M) -> Self {
        Named {
            name: name.into(),
            model,
        }
    }
}

impl<M: GenericModel> GenericModel for Named<M> {
    fn name(&self) -> &str {
        &self.name
    }
    fn nx(&self) -> usize {
        self.model.nx()
    }
    fn nu(&self) -> usize {
        self.model.nu()
    }
    fn positions(&self) -> usize {
        self.model.positions()
    }
    fn eval<T: Scalar>(&self, x: &[T], u: &[T], xdot: &mut [T]) {
        self.model.eval(x, u, xdot)
    }
    fn trace_point(&self) -> Vec<f64> {
        self.model.trace_point()
    }
}
