//! Small tch helpers shared by the networks of the learner.

use tch::nn::{self, Module};

/// A multilayer perceptron with ReLU between layers (none after the last), optional dropout
/// after each hidden activation.
#[derive(Debug)]
pub struct Mlp {
    layers: Vec<nn::Linear>,
    dropout: f64,
}

impl Mlp {
    /// `sizes` = [input, hidden..., output].
    pub fn new(path: &nn::Path, sizes: &[i64], dropout: f64) -> Self {
        assert!(sizes.len() >= 2, "an MLP needs an input and an output size");
        let layers = sizes
            .windows(2)
            .enumerate()
            .map(|(i, w)| nn::linear(path / format!("l{i}"), w[0], w[1], Default::default()))
            .collect();
        Self { layers, dropout }
    }

    /// Forward pass; dropout is active only when `train` is true.
    pub fn forward_t(&self, xs: &tch::Tensor, train: bool) -> tch::Tensor {
        let last = self.layers.len() - 1;
        let mut x = xs.shallow_clone();
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(&x);
            if i < last {
                x = x.relu();
                if self.dropout > 0.0 {
                    x = x.dropout(self.dropout, train);
                }
            }
        }
        x
    }

    /// The rate of the dropout after each hidden activation.
    pub fn dropout(&self) -> f64 {
        self.dropout
    }

    /// The width of each hidden layer, in order: the shapes of the dropout noise.
    pub fn hidden_widths(&self) -> Vec<i64> {
        let hidden = &self.layers[..self.layers.len() - 1];
        hidden.iter().map(|l| l.ws.size()[0]).collect()
    }

    /// `forward_t(xs, true)` with the dropout noise given instead of drawn: `noise[i]` (of shape
    /// `[rows, hidden_widths()[i]]`, 0 or `1 / (1 - p)`) multiplies hidden activation `i`, as
    /// libtorch's dropout multiplies it by the noise it draws; no noise, no dropout.
    pub fn forward_with_noise(&self, xs: &tch::Tensor, noise: &[tch::Tensor]) -> tch::Tensor {
        let last = self.layers.len() - 1;
        assert!(
            noise.is_empty() || noise.len() == last,
            "one dropout noise per hidden layer, or none"
        );
        let mut x = xs.shallow_clone();
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(&x);
            if i < last {
                x = x.relu();
                if let Some(n) = noise.get(i) {
                    // Not `*=`: the in-place product would overwrite what relu's gradient reads.
                    x = x.g_mul(n);
                }
            }
        }
        x
    }
}

impl Module for Mlp {
    fn forward(&self, xs: &tch::Tensor) -> tch::Tensor {
        self.forward_t(xs, false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind, Tensor, nn::OptimizerConfig};

    /// Proves the libtorch link works: a small MLP fits y = sin(3x) with Adam.
    #[test]
    fn mlp_regression_loss_falls() {
        tch::manual_seed(7);
        let vs = nn::VarStore::new(Device::Cpu);
        let mlp = Mlp::new(&vs.root(), &[1, 32, 32, 1], 0.0);
        let mut opt = nn::Adam::default().build(&vs, 1e-2).unwrap();
        let x = Tensor::linspace(-1.0, 1.0, 128, (Kind::Float, Device::Cpu)).unsqueeze(1);
        let y = (&x * 3.0).sin();
        let loss_of = |mlp: &Mlp| {
            mlp.forward(&x)
                .mse_loss(&y, tch::Reduction::Mean)
                .double_value(&[])
        };
        let initial = loss_of(&mlp);
        for _ in 0..500 {
            let loss = mlp.forward_t(&x, true).mse_loss(&y, tch::Reduction::Mean);
            opt.backward_step(&loss);
        }
        let fin = loss_of(&mlp);
        assert!(fin < 1e-3, "loss {initial} -> {fin}");
        assert!(fin < initial / 50.0, "loss {initial} -> {fin}");
    }
}
