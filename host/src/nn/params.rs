//! Named flat parameter tensors and seeded initialisation.
//!
//! Every network keeps all its parameters in ONE contiguous `Vec<T>`; a [`Layout`] names the
//! tensors inside it (name, shape, offset). Optimizers, gradient clipping and the A3C
//! gradient push work on the flat vector; checkpoints (safetensors) and the quantizing
//! exporter walk [`Layout::specs`]. Gradients use the same layout (a `Vec<T>` of
//! [`Layout::len`] elements).

use super::Float;

/// One named tensor inside a flat parameter vector.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ParamSpec {
    /// Dotted name, e.g. `actor.dense0.kernel`.
    pub name: String,
    /// Shape; dense kernels are `[in, out]` row-major (y = x K + b), biases `[out]`.
    pub shape: Vec<usize>,
    /// Offset of the first element in the flat vector.
    pub offset: usize,
}

impl ParamSpec {
    /// Number of elements.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }
    /// Whether the tensor has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Index range inside the flat vector.
    pub fn range(&self) -> core::ops::Range<usize> {
        self.offset..self.offset + self.len()
    }
}

/// The names, shapes and offsets of every tensor of a network, in a fixed order.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Layout {
    specs: Vec<ParamSpec>,
    len: usize,
}

impl Layout {
    /// An empty layout.
    pub fn new() -> Self {
        Self::default()
    }
    /// Appends a tensor and returns its offset.
    pub fn push(&mut self, name: impl Into<String>, shape: &[usize]) -> usize {
        let offset = self.len;
        let spec = ParamSpec {
            name: name.into(),
            shape: shape.to_vec(),
            offset,
        };
        self.len += spec.len();
        self.specs.push(spec);
        offset
    }
    /// All tensors, in storage order.
    pub fn specs(&self) -> &[ParamSpec] {
        &self.specs
    }
    /// The tensor called `name`.
    pub fn get(&self, name: &str) -> Option<&ParamSpec> {
        self.specs.iter().find(|s| s.name == name)
    }
    /// Total number of scalars.
    pub fn len(&self) -> usize {
        self.len
    }
    /// Whether there are no parameters.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// The slice of `flat` holding tensor `name`.
    pub fn tensor<'a, T>(&self, flat: &'a [T], name: &str) -> Option<&'a [T]> {
        self.get(name).and_then(|s| flat.get(s.range()))
    }
    /// The mutable slice of `flat` holding tensor `name`.
    pub fn tensor_mut<'a, T>(&self, flat: &'a mut [T], name: &str) -> Option<&'a mut [T]> {
        let r = self.get(name)?.range();
        flat.get_mut(r)
    }
}

/// Something with a flat parameter vector described by a [`Layout`].
pub trait Parameterized<T: Float> {
    /// Names and shapes.
    fn layout(&self) -> &Layout;
    /// The flat parameters.
    fn params(&self) -> &[T];
    /// The flat parameters, mutable (optimizer steps, weight pulls).
    fn params_mut(&mut self) -> &mut [T];
    /// A zeroed gradient buffer of the right length.
    fn zero_grads(&self) -> Vec<T> {
        vec![T::ZERO; self.layout().len()]
    }
}

/// Implements [`Parameterized`] for a network type `$net<T>` that keeps its layout in a
/// `layout: Layout` field and its weights in `params: Vec<T>`.
macro_rules! impl_parameterized {
    ($net:ident) => {
        impl<T: $crate::nn::Float> $crate::nn::Parameterized<T> for $net<T> {
            fn layout(&self) -> &$crate::nn::Layout {
                &self.layout
            }
            fn params(&self) -> &[T] {
                &self.params
            }
            fn params_mut(&mut self) -> &mut [T] {
                &mut self.params
            }
        }
    };
}
pub(crate) use impl_parameterized;

/// The shared seeded generator (a seed gives bit-identical initial weights everywhere).
pub use ganglion_protocol::rng::SplitMix64;

/// Glorot/Xavier-uniform fill (TensorFlow's default dense initialiser, which the authors used):
/// U(-a, a) with a = sqrt(6 / (fan_in + fan_out)).
pub(crate) fn glorot_uniform<T: Float>(
    w: &mut [T],
    fan_in: usize,
    fan_out: usize,
    rng: &mut SplitMix64,
) {
    let a = (6.0 / (fan_in + fan_out) as f64).sqrt();
    for v in w {
        *v = T::from_f64(rng.uniform(-a, a));
    }
}
