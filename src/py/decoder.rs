//! `zerotouch.ContactDecoder` and `zerotouch.Prediction`.

use std::path::PathBuf;

use ndarray::{Axis, Ix2, Ix3};
use numpy::{IntoPyArray, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use super::convert::{detach, f32_array};
use crate::error::Error;
use crate::kernels::Precision;
use crate::model::{ContactDecoder as Decoder, Prediction as Outputs};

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
    deformation: Py<PyAny>,
    contact: Py<PyAny>,
    wrench: Py<PyAny>,
    fstar: Py<PyAny>,
    latent: Py<PyAny>,
    attention: Py<PyAny>,
}

fn shape_text(obj: &Py<PyAny>, py: Python<'_>) -> String {
    match obj.bind(py).cast::<numpy::PyUntypedArray>() {
        Ok(a) => format!("{:?}", a.shape()),
        Err(_) => "None".into(),
    }
}

#[pymethods]
impl PyPrediction {
    fn __repr__(&self, py: Python<'_>) -> String {
        format!(
            "Prediction(deformation={}, contact={}, wrench={}, fstar={}, latent={}, attention={})",
            shape_text(&self.deformation, py),
            shape_text(&self.contact, py),
            shape_text(&self.wrench, py),
            shape_text(&self.fstar, py),
            shape_text(&self.latent, py),
            shape_text(&self.attention, py),
        )
    }
}

impl PyPrediction {
    fn new(py: Python<'_>, out: Outputs, unbatched: bool) -> PyPrediction {
        macro_rules! arr {
            ($a:expr) => {
                if unbatched {
                    $a.remove_axis(Axis(0)).into_pyarray(py).into_any().unbind()
                } else {
                    $a.into_pyarray(py).into_any().unbind()
                }
            };
        }
        macro_rules! opt {
            ($a:expr) => {
                match $a {
                    Some(a) => arr!(a),
                    None => py.None(),
                }
            };
        }
        PyPrediction {
            deformation: opt!(out.deformation),
            contact: opt!(out.contact),
            wrench: arr!(out.wrench),
            fstar: arr!(out.fstar),
            latent: arr!(out.latent),
            attention: opt!(out.attention),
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
    ///
    /// Returns:
    ///     The loaded ContactDecoder.
    ///
    /// Raises:
    ///     CheckpointNotFoundError: the file does not exist.
    ///     CheckpointError: the file is not a valid checkpoint; the message names
    ///         the tensor or config key and the expected versus found value.
    #[staticmethod]
    #[pyo3(signature = (path, *, num_threads = None, precision = "fp32"))]
    fn load(
        py: Python<'_>,
        path: PathBuf,
        num_threads: Option<usize>,
        precision: &str,
    ) -> PyResult<Self> {
        let precision = Precision::parse(precision).ok_or_else(|| {
            Error::invalid(
                "precision",
                "\"fp32\" or \"bf16\"",
                format!("{precision:?}"),
            )
        })?;
        let (inner, fell_back) = detach(py, || {
            let mut inner = Decoder::load(&path, num_threads)?;
            let fell_back = inner.set_precision(precision);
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
    /// ``"fp32-avx512"`` or ``"fp32-faer"``.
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
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let dict = PyDict::new(py);
        let c = self.inner.config();
        dict.set_item("format", crate::model::config::FORMAT)?;
        dict.set_item("version", crate::model::config::VERSION)?;
        dict.set_item("variant", c.variant.name())?;
        dict.set_item("visual_dim", c.visual_dim)?;
        dict.set_item("state_dim", c.state_dim)?;
        dict.set_item("dim", c.dim)?;
        dict.set_item("depth", c.depth)?;
        dict.set_item("heads", c.heads)?;
        if c.mlp_ratio.fract() == 0.0 {
            dict.set_item("mlp_ratio", c.mlp_ratio as u64)?;
        } else {
            dict.set_item("mlp_ratio", c.mlp_ratio)?;
        }
        dict.set_item("state_hidden", c.state_hidden)?;
        dict.set_item("latent_dim", c.latent_dim)?;
        dict.set_item("grid", PyList::new(py, c.grid)?)?;
        dict.set_item("layer_norm_eps", c.layer_norm_eps)?;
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
    fn predict(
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

/// Add the decoder classes to the extension module.
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyContactDecoder>()?;
    m.add_class::<PyPrediction>()?;
    Ok(())
}
