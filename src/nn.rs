//! Burn utilities shared by the learned stages (the generator and the lifting policy): a
//! module's float parameters by path, and loading stored tensors back into a module
//! bit-exactly (refusing missing, extra or mis-shaped tensors by name).

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::tensor::{Device, Tensor, TensorData};

/// The environment variable that picks the generator's device: `flex` (burn's CPU backend,
/// the default) or, in a build with the `wgpu` cargo feature, `wgpu` (the default GPU
/// adapter). Rows made on wgpu are not bit-equal to flex's: floating-point sums run in
/// another order.
pub const DEVICE_VAR: &str = "MULTIGRASP_DEVICE";

/// The devices this build can run the generator on.
pub const DEVICES: &[&str] = if cfg!(feature = "wgpu") {
    &["flex", "wgpu"]
} else {
    &["flex"]
};

/// Whether [`DEVICE_VAR`] names a device of this build (unset: flex).
pub fn check_device() -> Result<(), String> {
    match std::env::var(DEVICE_VAR) {
        Err(std::env::VarError::NotPresent) => Ok(()),
        Ok(v) if DEVICES.contains(&v.as_str()) => Ok(()),
        Ok(v) if v == "wgpu" => Err(format!(
            "{DEVICE_VAR}=wgpu, but this build has no wgpu backend: build with `--features wgpu`"
        )),
        Ok(v) => Err(format!(
            "{DEVICE_VAR}={v:?} names no device; this build has {}",
            DEVICES.join(", ")
        )),
        Err(e) => Err(format!("{DEVICE_VAR}: {e}")),
    }
}

/// The device the generator trains (`.autodiff()`) and samples on: see [`DEVICE_VAR`].
pub fn device() -> Device {
    #[cfg(feature = "wgpu")]
    if std::env::var(DEVICE_VAR).as_deref() == Ok("wgpu") {
        return Device::wgpu(burn::tensor::DeviceKind::DefaultDevice);
    }
    Device::flex()
}

/// Every float parameter's id by path (what an optimiser's state is keyed by).
pub fn parameter_ids<M: Module>(m: &M) -> std::collections::BTreeMap<String, u64> {
    let mut c = Ids {
        path: Vec::new(),
        out: std::collections::BTreeMap::new(),
    };
    m.visit(&mut c);
    c.out
}

struct Ids {
    path: Vec<String>,
    out: std::collections::BTreeMap<String, u64>,
}

impl ModuleVisitor for Ids {
    fn enter_module(&mut self, name: &str, _: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.out.insert(self.path.join("."), param.id.val());
    }
}

/// Every float parameter: (path, shape, values), in module order.
pub fn parameters<M: Module>(m: &M) -> Vec<(String, Vec<usize>, Vec<f32>)> {
    let mut c = Collect {
        path: Vec::new(),
        out: Vec::new(),
    };
    m.visit(&mut c);
    c.out
}

struct Collect {
    path: Vec<String>,
    out: Vec<(String, Vec<usize>, Vec<f32>)>,
}

impl ModuleVisitor for Collect {
    fn enter_module(&mut self, name: &str, _: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val();
        let dims: Vec<usize> = t.shape().iter().copied().collect();
        let values = t.into_data().try_into_vec::<f32>().expect("f32 parameters");
        self.out.push((self.path.join("."), dims, values));
    }
}

/// One float parameter: (path, shape, values), as [`parameters`] lists them.
pub type Parameter = (String, Vec<usize>, Vec<f32>);

/// Stored tensors by path: (shape, values).
pub type Tensors = std::collections::BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// Why a set of stored tensors does not fit a model.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum LoadError {
    /// The model has a tensor the checkpoint lacks.
    #[error("the checkpoint has no tensor {0}")]
    Missing(String),
    /// Shapes differ.
    #[error(
        "tensor {name}: the checkpoint's shape is {stored:?}, the configured model's {model:?}"
    )]
    Shape {
        /// Tensor path.
        name: String,
        /// In the checkpoint.
        stored: Vec<usize>,
        /// In the model.
        model: Vec<usize>,
    },
    /// The checkpoint has tensors the model does not.
    #[error("the checkpoint has tensors the configured model does not: {0}")]
    Extra(String),
}

/// `m` with its float parameters replaced by `stored` (path -> shape, values), bit-exactly;
/// every parameter must be there with its shape, and nothing else.
pub fn load_parameters<M: Module>(
    m: M,
    stored: &std::collections::BTreeMap<String, (Vec<usize>, Vec<f32>)>,
) -> Result<M, LoadError> {
    load_parameters_with_ids(m, stored, None)
}

/// [`load_parameters`], giving each parameter the id it had (`ids` by path) so that a saved
/// optimiser state finds its parameters again.
pub fn load_parameters_with_ids<M: Module>(
    m: M,
    stored: &std::collections::BTreeMap<String, (Vec<usize>, Vec<f32>)>,
    ids: Option<&std::collections::BTreeMap<String, u64>>,
) -> Result<M, LoadError> {
    let mut l = Load {
        path: Vec::new(),
        stored,
        ids,
        used: Vec::new(),
        error: None,
    };
    let m = m.map(&mut l);
    if let Some(e) = l.error {
        return Err(e);
    }
    let extra: Vec<&String> = stored.keys().filter(|k| !l.used.contains(k)).collect();
    if !extra.is_empty() {
        return Err(LoadError::Extra(
            extra
                .iter()
                .map(|s| s.as_str())
                .collect::<Vec<_>>()
                .join(", "),
        ));
    }
    Ok(m)
}

struct Load<'a> {
    path: Vec<String>,
    stored: &'a std::collections::BTreeMap<String, (Vec<usize>, Vec<f32>)>,
    ids: Option<&'a std::collections::BTreeMap<String, u64>>,
    used: Vec<String>,
    error: Option<LoadError>,
}

impl ModuleMapper for Load<'_> {
    fn enter_module(&mut self, name: &str, _: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let name = self.path.join(".");
        let Some((shape, values)) = self.stored.get(&name) else {
            self.error.get_or_insert(LoadError::Missing(name));
            return param;
        };
        let model: Vec<usize> = param.val().shape().iter().copied().collect();
        if *shape != model || values.len() != model.iter().product::<usize>() {
            self.error.get_or_insert(LoadError::Shape {
                name,
                stored: shape.clone(),
                model,
            });
            return param;
        }
        let id = self.ids.and_then(|m| m.get(&name)).copied();
        self.used.push(name);
        match id {
            Some(id) => {
                let t = Tensor::<D>::from_data(
                    TensorData::new(values.clone(), shape.clone()),
                    &param.lazy_device(),
                );
                param.transform_for_load(t, ParamId::from(id))
            }
            None => param.map(|t| {
                let device = t.device();
                let grad = t.is_require_grad();
                Tensor::<D>::from_data(TensorData::new(values.clone(), shape.clone()), &device)
                    .set_require_grad(grad)
            }),
        }
    }
}
