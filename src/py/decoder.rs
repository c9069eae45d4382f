//! `zerotouch.ContactDecoder` and `zerotouch.Prediction`.

use std::path::PathBuf;

use ndarray::{Axis, Ix2, Ix3};
use numpy::{IntoPyArray, PyArray1, PyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};
use serde_json::{Map, Value};

use super::convert::{detach, f32_array, thread_count, type_name};
use crate::error::Error;
use crate::kernels::{KernelPath, Precision};
use crate::model::config::{Config, ARCHITECTURE_KEYS, METADATA_KEY};
use crate::model::{ContactDecoder as Decoder, Prediction as Outputs, Variant};

/// The FiLM-conditioned cross-attention ContactDecoder (Rust inference).
///
/// Load a checkpoint exported by ``zerotouch.nn.ZeroTouchDecoder.export`` with
/// :meth:`ContactDecoder.load`, then call :meth:`predict`. One decoder may be
/// used from several Python threads at once; the GIL is released while it runs.
#[pyclass(frozen, module = "zerotouch._core", name = "ContactDecoder")]
pub(crate) struct PyContactDecoder {
    inner: Decoder,
}

/// The outputs of :meth:`ContactDecoder.predict` (float32 numpy arrays).
///
/// Attributes:
///     deformation: (B, gh, gw, 3) dz, dx, dy in normalized units (multiply by
///         the checkpoint's ``norm.deform_scale`` for sensor units), or None for
///         variants without the dense head.
///     contact: (B, gh, gw) contact probability, or None.
///     wrench: (B, 6) Fx, Fy, Fz (N), Mx, My, Mz (N·m).
///     fstar: (B,) desired grasp-compression force F* (N, negative = compression).
///     latent: (B, latent_dim) the latent z.
///     attention: (B, T, N) last block's cross-attention weights averaged over
///         heads, or None unless ``return_attention=True`` (attention variants).
#[pyclass(frozen, get_all, module = "zerotouch._core", name = "Prediction")]
pub(crate) struct PyPrediction {
    deformation: Option<Py<PyArrayDyn<f32>>>,
    contact: Option<Py<PyArrayDyn<f32>>>,
    wrench: Py<PyArrayDyn<f32>>,
    fstar: Py<PyArrayDyn<f32>>,
    latent: Py<PyArrayDyn<f32>>,
    attention: Option<Py<PyArrayDyn<f32>>>,
}

fn shape_text(array: Option<&Py<PyArrayDyn<f32>>>, py: Python<'_>) -> String {
    match array {
        Some(a) => format!("{:?}", a.bind(py).shape()),
        None => "None".into(),
    }
}

#[pymethods]
impl PyPrediction {
    fn __repr__(&self, py: Python<'_>) -> String {
        format!(
            "Prediction(deformation={}, contact={}, wrench={}, fstar={}, latent={}, attention={})",
            shape_text(self.deformation.as_ref(), py),
            shape_text(self.contact.as_ref(), py),
            shape_text(Some(&self.wrench), py),
            shape_text(Some(&self.fstar), py),
            shape_text(Some(&self.latent), py),
            shape_text(self.attention.as_ref(), py),
        )
    }
}

impl PyContactDecoder {
    /// The Rust decoder (for `ZeroTouch`).
    pub(crate) fn inner(&self) -> &Decoder {
        &self.inner
    }
}

impl PyPrediction {
    fn new(py: Python<'_>, out: Outputs, unbatched: bool) -> PyPrediction {
        let array = |a: ndarray::ArrayD<f32>| -> Py<PyArrayDyn<f32>> {
            let a = if unbatched { a.remove_axis(Axis(0)) } else { a };
            a.into_pyarray(py).unbind()
        };
        PyPrediction {
            deformation: out.deformation.map(|a| array(a.into_dyn())),
            contact: out.contact.map(|a| array(a.into_dyn())),
            wrench: array(out.wrench.into_dyn()),
            fstar: array(out.fstar.into_dyn()),
            latent: array(out.latent.into_dyn()),
            attention: out.attention.map(|a| array(a.into_dyn())),
        }
    }
}

fn shape_error(name: &str, expected: &str, shape: &[usize]) -> PyErr {
    Error::invalid(name, expected, format!("shape {shape:?}")).into()
}

#[pymethods]
impl PyContactDecoder {
    /// Load a decoder checkpoint (SPEC section 1).
    ///
    /// Args:
    ///     path: a ``.safetensors`` file (str or os.PathLike).
    ///     num_threads: threads used by :meth:`predict` (default: all cores).
    ///     precision: ``"fp32"`` (default) or ``"bf16"``: bf16 weights and
    ///         activations in the matrix products (fp32 accumulation, softmax,
    ///         LayerNorm), on AMX tiles or AVX512-BF16, whichever the CPU has;
    ///         without bf16 support it falls back to fp32 with a warning.
    ///         :attr:`kernel` names the path in use.
    ///     kernel: run on this kernel path instead of the fastest one for
    ///         ``precision`` (for benchmarks and tests): ``"amx-bf16"``,
    ///         ``"avx512-bf16"``, ``"fp32-avx512"``, ``"fp32-avx2"`` or
    ///         ``"fp32-faer"``; it must be available on this CPU and agree
    ///         with ``precision`` if given.
    ///
    /// Returns:
    ///     The loaded ContactDecoder.
    ///
    /// Raises:
    ///     CheckpointNotFoundError: the file does not exist.
    ///     CheckpointError: the file is not a valid checkpoint; the message names
    ///         the tensor or config key and the expected versus found value.
    #[staticmethod]
    #[pyo3(
        signature = (path, *, num_threads = None, precision = None, kernel = None),
        text_signature = "(path, *, num_threads=None, precision='fp32', kernel=None)"
    )]
    fn load(
        py: Python<'_>,
        path: &Bound<'_, PyAny>,
        num_threads: Option<&Bound<'_, PyAny>>,
        precision: Option<&Bound<'_, PyAny>>,
        kernel: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let path: PathBuf = path
            .extract()
            .map_err(|_| Error::invalid("path", "a str or os.PathLike", type_name(path)))?;
        let num_threads = thread_count(num_threads)?;
        let precision =
            match precision.filter(|p| !p.is_none()) {
                None => None,
                Some(p) => {
                    let expected = "\"fp32\" or \"bf16\"";
                    let name: String = p
                        .extract()
                        .map_err(|_| Error::invalid("precision", expected, type_name(p)))?;
                    Some(Precision::parse(&name).ok_or_else(|| {
                        Error::invalid("precision", expected, format!("{name:?}"))
                    })?)
                }
            };
        let kernel = match kernel.filter(|k| !k.is_none()) {
            None => None,
            Some(k) => {
                let available: Vec<&str> = KernelPath::ALL
                    .into_iter()
                    .filter(|p| p.available())
                    .map(KernelPath::as_str)
                    .collect();
                let expected = format!("one of this CPU's kernel paths {available:?}");
                let name: String = k
                    .extract()
                    .map_err(|_| Error::invalid("kernel", &expected, type_name(k)))?;
                let path = KernelPath::parse(&name)
                    .filter(|p| p.available())
                    .ok_or_else(|| Error::invalid("kernel", &expected, format!("{name:?}")))?;
                if let Some(p) = precision {
                    if path.is_bf16() != (p == Precision::Bf16) {
                        return Err(Error::invalid(
                            "kernel",
                            format!("a {} kernel path (precision={:?})", p.as_str(), p.as_str()),
                            format!("{name:?}"),
                        )
                        .into());
                    }
                }
                Some(path)
            }
        };
        let (inner, fell_back) = detach(py, || {
            let mut inner = Decoder::load(&path, num_threads)?;
            let fell_back = match kernel {
                Some(path) => {
                    inner.set_kernel(path);
                    false
                }
                None => inner.set_precision(precision.unwrap_or(Precision::Fp32)),
            };
            Ok::<_, Error>((inner, fell_back))
        })?;
        if fell_back {
            PyErr::warn(
                py,
                &py.get_type::<pyo3::exceptions::PyRuntimeWarning>(),
                c"precision=\"bf16\": this CPU has no AVX512-BF16 or AMX-BF16; running in fp32",
                1,
            )?;
        }
        Ok(PyContactDecoder { inner })
    }

    /// The matrix-product kernel in use: ``"amx-bf16"``, ``"avx512-bf16"``,
    /// ``"fp32-avx512"``, ``"fp32-avx2"`` or ``"fp32-faer"``.
    #[getter]
    fn kernel(&self) -> &'static str {
        self.inner.kernel().as_str()
    }

    /// The precision of the matrix products: ``"fp32"`` or ``"bf16"``.
    #[getter]
    fn precision(&self) -> &'static str {
        self.inner.precision().as_str()
    }

    /// The architecture configuration (the SPEC keys of ``zerotouch_config``).
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_py(py, &self.inner.config().to_json())
    }

    /// The training-set normalization statistics (``norm.*`` tensors) as float32
    /// arrays: state_mean, state_std (S,), wrench_mean, wrench_std (6,),
    /// fstar_mean, fstar_std (1,), deform_scale (3,).
    #[getter]
    fn normalization<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let norm = self.inner.normalization();
        let dict = PyDict::new(py);
        let entries: [(&str, &[f32]); 7] = [
            ("state_mean", &norm.state_mean),
            ("state_std", &norm.state_std),
            ("wrench_mean", &norm.wrench_mean),
            ("wrench_std", &norm.wrench_std),
            ("fstar_mean", std::slice::from_ref(&norm.fstar_mean)),
            ("fstar_std", std::slice::from_ref(&norm.fstar_std)),
            ("deform_scale", &norm.deform_scale),
        ];
        for (name, values) in entries {
            dict.set_item(name, PyArray1::from_slice(py, values))?;
        }
        Ok(dict)
    }

    /// The ablation variant: state_only, pooled_rgb, attention_film,
    /// tactile_map or full.
    #[getter]
    fn variant(&self) -> &'static str {
        self.inner.config().variant.name()
    }

    /// Threads used by :meth:`predict`.
    #[getter]
    fn num_threads(&self) -> usize {
        self.inner.num_threads()
    }

    /// Run the decoder (SPEC section 2).
    ///
    /// Args:
    ///     visual: (B, N, visual_dim) patch tokens (e.g. DINOv2 ViT-S/14), any
    ///         N >= 1; or (N, visual_dim) for one unbatched sample.
    ///     gripper: (B, state_dim) gripper state, or (B,) when state_dim is 1;
    ///         for an unbatched sample a scalar or (state_dim,).
    ///     gravity: (B, 3) gravity direction in the gripper frame (any non-zero
    ///         norm), or (3,) for an unbatched sample.
    ///     return_attention: also return the last block's cross-attention map.
    ///
    /// Returns:
    ///     A Prediction (without the leading batch axis for unbatched input).
    ///
    /// Raises:
    ///     InvalidInputError: a shape does not match the config, a value is not
    ///         finite, or a gravity vector has norm < 1e-6 (names the argument).
    #[pyo3(signature = (visual, gripper, gravity, *, return_attention = false))]
    pub(crate) fn predict(
        &self,
        py: Python<'_>,
        visual: &Bound<'_, PyAny>,
        gripper: &Bound<'_, PyAny>,
        gravity: &Bound<'_, PyAny>,
        return_attention: bool,
    ) -> PyResult<PyPrediction> {
        let visual = f32_array(visual, "visual", &[2, 3])?;
        let unbatched = visual.ndim() == 2;
        let (gripper, gravity) = if unbatched {
            (
                f32_array(gripper, "gripper", &[0, 1])?,
                f32_array(gravity, "gravity", &[1])?,
            )
        } else {
            (
                f32_array(gripper, "gripper", &[1, 2])?,
                f32_array(gravity, "gravity", &[2])?,
            )
        };
        let mut v = visual.as_array();
        let mut gr = gripper.as_array();
        let mut gv = gravity.as_array();
        if unbatched {
            v = v.insert_axis(Axis(0));
            gv = gv.insert_axis(Axis(0));
            if gr.ndim() == 0 {
                gr = gr.insert_axis(Axis(0));
            }
            gr = gr.insert_axis(Axis(0));
        } else if gr.ndim() == 1 {
            gr = gr.insert_axis(Axis(1));
        }
        let v = v
            .into_dimensionality::<Ix3>()
            .map_err(|_| shape_error("visual", "a 3-d array", visual.shape()))?;
        let gr = gr
            .into_dimensionality::<Ix2>()
            .map_err(|_| shape_error("gripper", "a 2-d array", gripper.shape()))?;
        let gv = gv
            .into_dimensionality::<Ix2>()
            .map_err(|_| shape_error("gravity", "a 2-d array", gravity.shape()))?;
        let out = detach(py, || self.inner.predict(v, gr, gv, return_attention))?;
        Ok(PyPrediction::new(py, out, unbatched))
    }

    fn __repr__(&self) -> String {
        let c = self.inner.config();
        format!(
            "ContactDecoder(variant='{}', visual_dim={}, state_dim={}, dim={}, depth={}, \
             heads={}, latent_dim={}, grid=({}, {}), num_threads={})",
            c.variant.name(),
            c.visual_dim,
            c.state_dim,
            c.dim,
            c.depth,
            c.heads,
            c.latent_dim,
            c.grid[0],
            c.grid[1],
            self.inner.num_threads()
        )
    }
}

/// A JSON value as Python objects (dict, list, int, float, str, bool, None).
fn to_py<'py>(py: Python<'py>, value: &Value) -> PyResult<Bound<'py, PyAny>> {
    Ok(match value {
        Value::Null => py.None().into_bound(py),
        Value::Bool(b) => PyBool::new(py, *b).to_owned().into_any(),
        Value::Number(n) => match (n.as_u64(), n.as_i64()) {
            (Some(u), _) => u.into_pyobject(py)?.into_any(),
            (None, Some(i)) => i.into_pyobject(py)?.into_any(),
            _ => PyFloat::new(py, n.as_f64().unwrap_or(f64::NAN)).into_any(),
        },
        Value::String(s) => PyString::new(py, s).into_any(),
        Value::Array(items) => {
            let list = PyList::empty(py);
            for item in items {
                list.append(to_py(py, item)?)?;
            }
            list.into_any()
        }
        Value::Object(map) => {
            let dict = PyDict::new(py);
            for (k, v) in map {
                dict.set_item(k, to_py(py, v)?)?;
            }
            dict.into_any()
        }
    })
}

/// A Python config value as JSON: dict (str keys), list/tuple, int, float, str,
/// bool, None. Anything else is an error naming `path`.
fn from_py(obj: &Bound<'_, PyAny>, path: &str) -> PyResult<Value> {
    let unsupported =
        || -> PyErr { Error::invalid(path, "a JSON-like value", type_name(obj)).into() };
    if obj.is_none() {
        Ok(Value::Null)
    } else if let Ok(b) = obj.cast::<PyBool>() {
        Ok(Value::Bool(b.is_true()))
    } else if obj.is_instance_of::<PyInt>() {
        match (obj.extract::<u64>(), obj.extract::<i64>()) {
            (Ok(u), _) => Ok(Value::from(u)),
            (_, Ok(i)) => Ok(Value::from(i)),
            _ => Err(Error::invalid(path, "an integer within 64 bits", obj.to_string()).into()),
        }
    } else if let Ok(f) = obj.cast::<PyFloat>() {
        // Non-finite floats have no JSON form: keep the key's own error.
        Ok(serde_json::Number::from_f64(f.value())
            .map(Value::Number)
            .unwrap_or_else(|| Value::String(f.value().to_string())))
    } else if let Ok(s) = obj.cast::<PyString>() {
        Ok(Value::String(s.to_str()?.to_owned()))
    } else if obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>() {
        let mut items = Vec::new();
        for (i, item) in obj.try_iter()?.enumerate() {
            items.push(from_py(&item?, &format!("{path}[{i}]"))?);
        }
        Ok(Value::Array(items))
    } else if let Ok(dict) = obj.cast::<PyDict>() {
        let mut map = Map::new();
        for (k, v) in dict.iter() {
            let key: String = k
                .extract()
                .map_err(|_| Error::invalid(path, "str keys", type_name(&k)))?;
            let value = from_py(&v, &key)?;
            map.insert(key, value);
        }
        Ok(Value::Object(map))
    } else {
        Err(unsupported())
    }
}

/// Validate a decoder config (the keys of SPEC section 1's ``zerotouch_config``)
/// with the same rules as the checkpoint loader.
///
/// Args:
///     config: a dict of config keys. Unknown keys are an error; integer keys
///         must be ints (a float ``mlp_ratio`` such as 2.5 or 4.0 is an error);
///         missing keys take the defaults of a new model.
///     complete: require every architecture key (all but ``format`` and
///         ``version``), as a stored config must have.
///
/// Returns:
///     The full config, defaults filled, as the checkpoint stores it.
///
/// Raises:
///     InvalidInputError: a key is unknown, missing (``complete``), of the wrong
///         type or out of range; the message names the key, expected and found.
#[pyfunction]
#[pyo3(signature = (config, *, complete = false))]
fn validate_decoder_config<'py>(
    py: Python<'py>,
    config: &Bound<'py, PyAny>,
    complete: bool,
) -> PyResult<Bound<'py, PyAny>> {
    if !config.is_instance_of::<PyDict>() {
        return Err(Error::invalid("config", "a dict", type_name(config)).into());
    }
    let Value::Object(obj) = from_py(config, "config")? else {
        unreachable!("a dict converts to an object")
    };
    let required = if complete { ARCHITECTURE_KEYS } else { &[] };
    let parsed = Config::from_object(obj, required).map_err(|e| match e {
        Error::Checkpoint {
            key,
            expected,
            found,
        } => {
            let prefix = format!("{METADATA_KEY}.");
            let name = key.strip_prefix(&prefix).unwrap_or(&key);
            Error::invalid(name, expected, found)
        }
        other => other,
    })?;
    to_py(py, &parsed.to_json())
}

/// Add the decoder classes, the variant lists and the config validation to the
/// extension module.
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyContactDecoder>()?;
    m.add_class::<PyPrediction>()?;
    m.add_function(wrap_pyfunction!(validate_decoder_config, m)?)?;
    let names = |keep: fn(Variant) -> bool| -> Vec<&'static str> {
        Variant::ALL
            .into_iter()
            .filter(|v| keep(*v))
            .map(Variant::name)
            .collect()
    };
    // `setattr`, not `add`: the constants stay out of `__all__`, like the
    // module's other names the stub lists.
    let py = m.py();
    m.setattr("VARIANTS", PyTuple::new(py, names(|_| true))?)?;
    m.setattr(
        "ATTENTION_VARIANTS",
        PyTuple::new(py, names(Variant::has_attention))?,
    )?;
    m.setattr(
        "DENSE_VARIANTS",
        PyTuple::new(py, names(Variant::has_dense_head))?,
    )?;
    Ok(())
}
