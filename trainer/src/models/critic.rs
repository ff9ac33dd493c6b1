//! The critics' MLP head: Q(s, g, a).

use tch::Tensor;
use tch::nn::{self, Module};

use super::{mlp, small_uniform};

/// Q(s, g, a): `layers` × (Linear, SiLU) then a scalar head initialised U(±1e-3).
#[derive(Debug)]
pub struct CriticMlp {
    layers: Vec<nn::Linear>,
    out: nn::Linear,
}

impl CriticMlp {
    pub fn new(p: &nn::Path<'_>, input: i64, layers: i64, hidden: i64) -> Self {
        let mut dims = vec![input];
        dims.extend(std::iter::repeat_n(hidden, layers as usize));
        Self {
            layers: mlp(p, &dims, "fc"),
            out: nn::linear(p / "out", hidden, 1, small_uniform()),
        }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        let h = self
            .layers
            .iter()
            .fold(x.shallow_clone(), |x, l| l.forward(&x).silu());
        self.out.forward(&h).squeeze_dim(-1)
    }
}
