//! `zerotouch.VisualEncoder`, `zerotouch.EncoderOutput` and `zerotouch.ZeroTouch`.

use std::borrow::Cow;
use std::path::PathBuf;

use ndarray::{Axis, Ix4};
use numpy::{IntoPyArray, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use super::convert::{contiguous, detach, f32_array, i64_array, thread_count};
use super::decoder::{PyContactDecoder, PyPrediction};
use crate::error::Error;
use crate::kernels::Precision;
use crate::vision::{Encoded, Layout, PosInterpolation, Preprocess, VisualEncoder};

/// The DINOv2 ViT visual encoder (Rust inference, fp32 or bf16).
///
/// Load a transformers ``Dinov2Model`` folder or a timm state dict with
/// :meth:`VisualEncoder.load`; :meth:`encode` takes uint8 RGB images and does
/// the DINOv2 preprocessing itself, :meth:`encode_pixels` takes normalized
/// ``pixel_values``. Safe to share across threads; the GIL is released.
#[pyclass(frozen, module = "zerotouch._core", name = "VisualEncoder")]
pub(crate) struct PyVisualEncoder {
    inner: VisualEncoder,
}

/// Patch tokens and CLS tokens (``encode(..., return_cls=True)``).
///
/// Attributes:
///     tokens: (B, N, D) patch tokens after the final LayerNorm, float32
///         ((N, D) for one unbatched image).
///     cls: (B, D) CLS tokens after the final LayerNorm ((D,) unbatched).
#[pyclass(frozen, get_all, module = "zerotouch._core", name = "EncoderOutput")]
pub(crate) struct PyEncoderOutput {
    tokens: Py<PyAny>,
    cls: Py<PyAny>,
}

#[pymethods]
impl PyEncoderOutput {
    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let shape = |o: &Py<PyAny>| -> PyResult<String> {
            Ok(format!(
                "{:?}",
                o.bind(py).cast::<numpy::PyUntypedArray>()?.shape()
            ))
        };
        Ok(format!(
            "EncoderOutput(tokens={}, cls={})",
            shape(&self.tokens)?,
            shape(&self.cls)?
        ))
    }
}

fn output(py: Python<'_>, out: Encoded, unbatched: bool, return_cls: bool) -> Py<PyAny> {
    let tokens = if unbatched {
        out.tokens
            .remove_axis(Axis(0))
            .into_pyarray(py)
            .into_any()
            .unbind()
    } else {
        out.tokens.into_pyarray(py).into_any().unbind()
    };
    match out.cls {
        Some(cls) if return_cls => {
            let cls = if unbatched {
                cls.remove_axis(Axis(0))
                    .into_pyarray(py)
                    .into_any()
                    .unbind()
            } else {
                cls.into_pyarray(py).into_any().unbind()
            };
            Py::new(py, PyEncoderOutput { tokens, cls })
                .expect("allocate EncoderOutput")
                .into_any()
        }
        _ => tokens,
    }
}

/// Images as a contiguous uint8 (B, H, W, 3) buffer; `unbatched` for (H, W, 3).
struct Images<'a> {
    data: Cow<'a, [u8]>,
    shape: [usize; 4],
    unbatched: bool,
}

fn dtype_kind(obj: &Bound<'_, PyAny>) -> Option<String> {
    obj.getattr("dtype")
        .and_then(|d| d.getattr("kind"))
        .and_then(|k| k.extract::<String>())
        .ok()
}

fn extract_images<'py>(obj: &Bound<'py, PyAny>) -> PyResult<(Vec<u8>, [usize; 4], bool)> {
    let name = "images";
    let expected = "uint8 RGB (B, H, W, 3) or (H, W, 3), or floats in [0, 1]";
    let shape_of = |shape: &[usize]| -> PyResult<([usize; 4], bool)> {
        match *shape {
            [h, w, 3] => Ok(([1, h, w, 3], true)),
            [b, h, w, 3] => Ok(([b, h, w, 3], false)),
            _ => Err(Error::invalid(name, expected, format!("shape {shape:?}")).into()),
        }
    };
    if let Ok(a) = obj.cast::<PyArrayDyn<u8>>() {
        let a = a.readonly();
        let (shape, unbatched) = shape_of(a.shape())?;
        let view = a.as_array();
        return Ok((contiguous(&view).into_owned(), shape, unbatched));
    }
    let np = obj.py().import("numpy")?;
    let arr = np
        .getattr("asarray")?
        .call1((obj,))
        .map_err(|_| Error::invalid(name, expected, "an object numpy cannot convert"))?;
    let kind = dtype_kind(&arr).unwrap_or_default();
    match kind.as_str() {
        "f" => {
            let a = f32_array(&arr, name, &[3, 4])?;
            let (shape, unbatched) = shape_of(a.shape())?;
            let view = a.as_array();
            let data = contiguous(&view);
            if let Some(i) = data.iter().position(|v| !(0.0..=1.0).contains(v)) {
                return Err(Error::invalid(
                    name,
                    "float values in [0, 1] (or uint8 in [0, 255])",
                    format!("{} at flat index {i}", data[i]),
                )
                .into());
            }
            let bytes = data.iter().map(|v| (v * 255.0).round() as u8).collect();
            Ok((bytes, shape, unbatched))
        }
        "i" | "u" => {
            let a = i64_array(&arr, name, &[3, 4])?;
            let (shape, unbatched) = shape_of(a.shape())?;
            let view = a.as_array();
            let data = contiguous(&view);
            if let Some(i) = data.iter().position(|v| !(0..=255).contains(v)) {
                return Err(Error::invalid(
                    name,
                    "integer values in [0, 255]",
                    format!("{} at flat index {i}", data[i]),
                )
                .into());
            }
            Ok((data.iter().map(|&v| v as u8).collect(), shape, unbatched))
        }
        other => Err(Error::invalid(name, expected, format!("dtype kind {other:?}")).into()),
    }
}

fn images<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Images<'static>> {
    let (data, shape, unbatched) = extract_images(obj)?;
    Ok(Images {
        data: Cow::Owned(data),
        shape,
        unbatched,
    })
}

/// `crop_size`: an int (square), a (height, width) pair, or None (no crop).
pub(crate) struct CropArg(Option<[usize; 2]>);

/// The default centre crop, 224 x 224.
const DEFAULT_CROP: CropArg = CropArg(Some([224, 224]));

impl<'a, 'py> FromPyObject<'a, 'py> for CropArg {
    type Error = PyErr;

    fn extract(obj: Borrowed<'a, 'py, PyAny>) -> PyResult<Self> {
        if obj.is_none() {
            return Ok(CropArg(None));
        }
        let bad = || -> PyErr {
            Error::invalid(
                "crop_size",
                "a positive int, a (height, width) pair or None",
                obj.to_string(),
            )
            .into()
        };
        let positive = |v: i64| usize::try_from(v).ok().filter(|v| *v > 0).ok_or_else(bad);
        if obj.is_instance_of::<pyo3::types::PyBool>() {
            return Err(bad());
        }
        if let Ok(v) = obj.extract::<i64>() {
            let v = positive(v)?;
            return Ok(CropArg(Some([v, v])));
        }
        let pair: Vec<i64> = obj.extract().map_err(|_| bad())?;
        match pair.as_slice() {
            [h, w] => Ok(CropArg(Some([positive(*h)?, positive(*w)?]))),
            _ => Err(bad()),
        }
    }
}

/// `shortest_edge`: a positive int or None (no resize).
pub(crate) struct EdgeArg(Option<usize>);

const DEFAULT_EDGE: EdgeArg = EdgeArg(Some(256));

impl<'a, 'py> FromPyObject<'a, 'py> for EdgeArg {
    type Error = PyErr;

    fn extract(obj: Borrowed<'a, 'py, PyAny>) -> PyResult<Self> {
        if obj.is_none() {
            return Ok(EdgeArg(None));
        }
        let bad = || -> PyErr {
            Error::invalid("shortest_edge", "a positive int or None", obj.to_string()).into()
        };
        if obj.is_instance_of::<pyo3::types::PyBool>() {
            return Err(bad());
        }
        let v: i64 = obj.extract().map_err(|_| bad())?;
        let v = usize::try_from(v).ok().filter(|v| *v > 0).ok_or_else(bad)?;
        Ok(EdgeArg(Some(v)))
    }
}

fn preprocess_of(shortest_edge: EdgeArg, crop: CropArg) -> Preprocess {
    Preprocess {
        shortest_edge: shortest_edge.0,
        crop: crop.0,
        ..Preprocess::default()
    }
}

/// `precision`: ``"fp32"`` (also for None/absent) or ``"bf16"``.
fn parse_precision(precision: Option<&Bound<'_, PyAny>>) -> PyResult<Precision> {
    let Some(p) = precision.filter(|p| !p.is_none()) else {
        return Ok(Precision::Fp32);
    };
    let expected = "\"fp32\" or \"bf16\"";
    let name: String = p
        .extract()
        .map_err(|_| Error::invalid("precision", expected, super::convert::type_name(p)))?;
    Ok(Precision::parse(&name)
        .ok_or_else(|| Error::invalid("precision", expected, format!("{name:?}")))?)
}

impl PyVisualEncoder {
    fn encode_images(
        &self,
        py: Python<'_>,
        images: &Bound<'_, PyAny>,
        prep: &Preprocess,
        return_cls: bool,
    ) -> PyResult<(Encoded, bool)> {
        let img = self::images(images)?;
        let [b, h, w, _] = img.shape;
        let out = detach(py, || {
            self.inner.encode(&img.data, b, h, w, prep, return_cls)
        })?;
        Ok((out, img.unbatched))
    }
}

#[pymethods]
impl PyVisualEncoder {
    /// Load a DINOv2 ViT (SPEC section 7). Nothing is ever downloaded.
    ///
    /// Args:
    ///     path: a transformers ``Dinov2Model`` folder (``config.json`` +
    ///         ``model.safetensors``, as ``save_pretrained`` writes it and as
    ///         facebook/dinov2-small/base/large ship it), that
    ///         ``model.safetensors`` file (``config.json`` beside it), or a timm
    ///         ``vit_*_patch14_dinov2`` state dict saved as safetensors.
    ///     num_threads: threads used per call (default: all cores).
    ///     precision: ``"fp32"`` (default) or ``"bf16"``: bf16 weights and
    ///         activations in the matrix products (fp32 accumulation, softmax,
    ///         LayerNorm and residual stream), on AMX tiles or AVX512-BF16,
    ///         whichever the CPU has; without bf16 support it falls back to
    ///         fp32 with a warning. :attr:`kernel` names the path in use.
    ///     interpolation: position-embedding interpolation for grids other than
    ///         the trained one: ``"transformers"`` (transformers >= 4.45,
    ///         the default) or ``"torch_hub"`` (the facebookresearch/dinov2
    ///         torch.hub model's ``scale_factor=(H/p + 0.1) / g``).
    ///
    /// Raises:
    ///     CheckpointNotFoundError: the file does not exist.
    ///     CheckpointError: a missing, unexpected or mis-shaped tensor, a bad
    ///         config or a corrupt file (names the tensor or key).
    ///     InvalidInputError: a bad ``num_threads``, ``precision`` or
    ///         ``interpolation``.
    #[staticmethod]
    #[pyo3(
        signature = (path, *, num_threads = None, precision = None, interpolation = "transformers"),
        text_signature = "(path, *, num_threads=None, precision='fp32', interpolation='transformers')"
    )]
    fn load(
        py: Python<'_>,
        path: PathBuf,
        num_threads: Option<&Bound<'_, PyAny>>,
        precision: Option<&Bound<'_, PyAny>>,
        interpolation: &str,
    ) -> PyResult<Self> {
        let precision = parse_precision(precision)?;
        let mode = match interpolation {
            "transformers" => PosInterpolation::Transformers,
            "torch_hub" => PosInterpolation::TorchHub,
            other => {
                return Err(Error::invalid(
                    "interpolation",
                    "\"transformers\" or \"torch_hub\"",
                    format!("{other:?}"),
                )
                .into())
            }
        };
        let threads = thread_count(num_threads)?;
        let inner = detach(py, || VisualEncoder::load_with(&path, threads, precision))?
            .with_interpolation(mode);
        if inner.fell_back() {
            PyErr::warn(
                py,
                &py.get_type::<pyo3::exceptions::PyRuntimeWarning>(),
                c"precision=\"bf16\": this CPU has no AVX512-BF16 or AMX-BF16; the encoder runs in fp32",
                1,
            )?;
        }
        Ok(PyVisualEncoder { inner })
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

    /// The architecture (hidden_size, num_hidden_layers, num_attention_heads,
    /// patch_size, mlp_hidden, num_channels, layer_norm_eps, image_size).
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let c = self.inner.config();
        let d = PyDict::new(py);
        d.set_item("hidden_size", c.hidden_size)?;
        d.set_item("num_hidden_layers", c.num_layers)?;
        d.set_item("num_attention_heads", c.num_heads)?;
        d.set_item("patch_size", c.patch_size)?;
        d.set_item("mlp_hidden", c.mlp_hidden)?;
        d.set_item("num_channels", c.num_channels)?;
        d.set_item("layer_norm_eps", c.layer_norm_eps)?;
        d.set_item("image_size", c.pos_grid * c.patch_size)?;
        Ok(d)
    }

    /// Token width D (384 for ViT-S).
    #[getter]
    fn hidden_size(&self) -> usize {
        self.inner.config().hidden_size
    }

    /// Patch size in pixels (14).
    #[getter]
    fn patch_size(&self) -> usize {
        self.inner.config().patch_size
    }

    /// ``"huggingface"`` or ``"timm"``: the layout the weights were read from.
    #[getter]
    fn layout(&self) -> &'static str {
        match self.inner.layout() {
            Layout::HuggingFace => "huggingface",
            Layout::Timm => "timm",
        }
    }

    /// ``"transformers"`` or ``"torch_hub"``.
    #[getter]
    fn interpolation(&self) -> &'static str {
        self.inner.interpolation().name()
    }

    /// Threads used per call.
    #[getter]
    fn num_threads(&self) -> usize {
        self.inner.num_threads()
    }

    /// Patch tokens for normalized pixel values.
    ///
    /// Args:
    ///     pixel_values: (B, 3, H, W) float (as transformers' ``pixel_values``),
    ///         H and W any positive multiples of the patch size.
    ///     return_cls: also return the CLS tokens.
    ///
    /// Returns:
    ///     (B, N, D) float32 patch tokens after the final LayerNorm
    ///     (``Dinov2Model(pixel_values).last_hidden_state[:, 1:]``), or an
    ///     EncoderOutput with ``tokens`` and ``cls`` when ``return_cls``.
    ///
    /// Raises:
    ///     InvalidInputError: wrong rank, dtype or channels, a size that is
    ///         not a multiple of the patch size, or a non-finite value.
    #[pyo3(signature = (pixel_values, *, return_cls = false))]
    fn encode_pixels(
        &self,
        py: Python<'_>,
        pixel_values: &Bound<'_, PyAny>,
        return_cls: bool,
    ) -> PyResult<Py<PyAny>> {
        let name = "pixel_values";
        match dtype_kind(pixel_values).as_deref() {
            Some("f") | None => {}
            Some(k) => {
                return Err(Error::invalid(
                    name,
                    "a float array of normalized pixel values (use encode() for uint8 images)",
                    format!("dtype kind {k:?}"),
                )
                .into())
            }
        }
        let arr = f32_array(pixel_values, name, &[4])?;
        let view = arr
            .as_array()
            .into_dimensionality::<Ix4>()
            .map_err(|_| Error::invalid(name, "a 4-d array", format!("shape {:?}", arr.shape())))?;
        let out = detach(py, || self.inner.encode_pixels(view, return_cls))?;
        Ok(output(py, out, false, return_cls))
    }

    /// Preprocess and encode RGB images (preprocessing in Rust).
    ///
    /// The preprocessing is DINOv2's ``preprocessor_config.json`` as
    /// transformers' ``BitImageProcessor`` applies it with Pillow: resize the
    /// shortest edge to ``shortest_edge`` (Pillow bicubic), centre-crop
    /// ``crop_size``, rescale by 1/255, ImageNet mean and std.
    ///
    /// Args:
    ///     images: uint8 RGB (B, H, W, 3) or (H, W, 3); floats are taken as
    ///         [0, 1] and rounded to uint8 first.
    ///     shortest_edge: resize target of the shortest edge (None: no resize).
    ///     crop_size: centre crop, an int or (height, width), multiples of the
    ///         patch size. None: no crop; the resized image is resized to the
    ///         nearest multiple of the patch size on each side instead.
    ///     return_cls: also return the CLS tokens.
    ///
    /// Returns:
    ///     (B, N, D) float32 patch tokens ((N, D) for one (H, W, 3) image), or
    ///     an EncoderOutput when ``return_cls``.
    #[pyo3(signature = (images, *, shortest_edge = DEFAULT_EDGE, crop_size = DEFAULT_CROP, return_cls = false))]
    fn encode(
        &self,
        py: Python<'_>,
        images: &Bound<'_, PyAny>,
        shortest_edge: EdgeArg,
        crop_size: CropArg,
        return_cls: bool,
    ) -> PyResult<Py<PyAny>> {
        let prep = preprocess_of(shortest_edge, crop_size);
        let (out, unbatched) = self.encode_images(py, images, &prep, return_cls)?;
        Ok(output(py, out, unbatched, return_cls))
    }

    /// The preprocessing of :meth:`encode` alone.
    ///
    /// Args:
    ///     images, shortest_edge, crop_size: as in :meth:`encode`.
    ///
    /// Returns:
    ///     (B, 3, H', W') float32 normalized pixel values ((3, H', W')
    ///     unbatched), what :meth:`encode_pixels` takes.
    #[pyo3(signature = (images, *, shortest_edge = DEFAULT_EDGE, crop_size = DEFAULT_CROP))]
    fn preprocess(
        &self,
        py: Python<'_>,
        images: &Bound<'_, PyAny>,
        shortest_edge: EdgeArg,
        crop_size: CropArg,
    ) -> PyResult<Py<PyAny>> {
        let prep = preprocess_of(shortest_edge, crop_size);
        let img = self::images(images)?;
        let [b, h, w, _] = img.shape;
        let pixels = detach(py, || self.inner.preprocess(&img.data, b, h, w, &prep))?;
        Ok(if img.unbatched {
            pixels
                .remove_axis(Axis(0))
                .into_pyarray(py)
                .into_any()
                .unbind()
        } else {
            pixels.into_pyarray(py).into_any().unbind()
        })
    }

    fn __repr__(&self) -> String {
        let c = self.inner.config();
        format!(
            "VisualEncoder(hidden_size={}, num_hidden_layers={}, num_attention_heads={}, \
             patch_size={}, layout='{}', interpolation='{}', num_threads={}, kernel='{}')",
            c.hidden_size,
            c.num_layers,
            c.num_heads,
            c.patch_size,
            self.layout(),
            self.interpolation(),
            self.inner.num_threads(),
            self.kernel()
        )
    }
}

/// The encoder and the decoder in one call: RGB images to contact.
///
/// ``ZeroTouch(encoder, decoder)`` checks that the encoder's hidden size is the
/// decoder's ``visual_dim``. :meth:`predict` preprocesses and encodes the images
/// in Rust and runs the decoder on the patch tokens. Safe to share across
/// threads; the GIL is released while each model runs.
#[pyclass(frozen, module = "zerotouch._core", name = "ZeroTouch")]
pub(crate) struct PyZeroTouch {
    encoder: Py<PyVisualEncoder>,
    decoder: Py<PyContactDecoder>,
    prep: Preprocess,
}

#[pymethods]
impl PyZeroTouch {
    /// Combine a loaded encoder and decoder.
    ///
    /// Args:
    ///     encoder: a VisualEncoder.
    ///     decoder: a ContactDecoder whose ``visual_dim`` is the encoder's
    ///         hidden size.
    ///     shortest_edge, crop_size: the image preprocessing (as in
    ///         :meth:`VisualEncoder.encode`; default 256 and 224).
    ///
    /// Raises:
    ///     InvalidInputError: the encoder's hidden size is not the decoder's
    ///         ``visual_dim``, or bad preprocessing sizes.
    #[new]
    #[pyo3(signature = (encoder, decoder, *, shortest_edge = DEFAULT_EDGE, crop_size = DEFAULT_CROP))]
    fn new(
        encoder: Py<PyVisualEncoder>,
        decoder: Py<PyContactDecoder>,
        shortest_edge: EdgeArg,
        crop_size: CropArg,
    ) -> PyResult<Self> {
        let prep = preprocess_of(shortest_edge, crop_size);
        let enc = encoder.get();
        prep.validate(enc.inner.config().patch_size)?;
        let d = enc.inner.config().hidden_size;
        let dv = decoder.get().inner().config().visual_dim;
        if d != dv {
            return Err(Error::invalid(
                "encoder",
                format!("hidden size {dv} (the decoder's visual_dim)"),
                format!("hidden size {d}"),
            )
            .into());
        }
        Ok(PyZeroTouch {
            encoder,
            decoder,
            prep,
        })
    }

    /// Load both models.
    ///
    /// Args:
    ///     encoder_path: as in :meth:`VisualEncoder.load`.
    ///     decoder_path: as in :meth:`ContactDecoder.load`.
    ///     num_threads: threads of each model (default: all cores).
    ///     shortest_edge, crop_size: the image preprocessing.
    ///     precision: ``"fp32"`` (default) or ``"bf16"``, for both models (as
    ///         in :meth:`VisualEncoder.load` and :meth:`ContactDecoder.load`).
    #[staticmethod]
    #[pyo3(
        signature = (encoder_path, decoder_path, *, num_threads = None, shortest_edge = DEFAULT_EDGE, crop_size = DEFAULT_CROP, precision = None),
        text_signature = "(encoder_path, decoder_path, *, num_threads=None, shortest_edge=256, crop_size=224, precision='fp32')"
    )]
    #[allow(clippy::too_many_arguments)]
    fn load(
        py: Python<'_>,
        encoder_path: PathBuf,
        decoder_path: &Bound<'_, PyAny>,
        num_threads: Option<&Bound<'_, PyAny>>,
        shortest_edge: EdgeArg,
        crop_size: CropArg,
        precision: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let name = parse_precision(precision)?.as_str();
        let name = pyo3::types::PyString::new(py, name).into_any();
        let encoder =
            PyVisualEncoder::load(py, encoder_path, num_threads, Some(&name), "transformers")?;
        let cls = py.get_type::<PyContactDecoder>();
        let kwargs = PyDict::new(py);
        kwargs.set_item("num_threads", num_threads)?;
        kwargs.set_item("precision", &name)?;
        let decoder = cls
            .call_method("load", (decoder_path,), Some(&kwargs))?
            .cast_into::<PyContactDecoder>()?
            .unbind();
        Self::new(Py::new(py, encoder)?, decoder, shortest_edge, crop_size)
    }

    /// The VisualEncoder.
    #[getter]
    fn encoder(&self, py: Python<'_>) -> Py<PyVisualEncoder> {
        self.encoder.clone_ref(py)
    }

    /// The ContactDecoder.
    #[getter]
    fn decoder(&self, py: Python<'_>) -> Py<PyContactDecoder> {
        self.decoder.clone_ref(py)
    }

    /// From wrist RGB images to contact.
    ///
    /// Args:
    ///     images: uint8 RGB (B, H, W, 3), or (H, W, 3) for one unbatched
    ///         sample (floats in [0, 1] are accepted too).
    ///     gripper: (B, state_dim) gripper state (as ContactDecoder.predict).
    ///     gravity: (B, 3) gravity direction in the gripper frame.
    ///     return_attention: also return the decoder's attention map.
    ///
    /// Returns:
    ///     The decoder's Prediction.
    #[pyo3(signature = (images, gripper, gravity, *, return_attention = false))]
    fn predict(
        &self,
        py: Python<'_>,
        images: &Bound<'_, PyAny>,
        gripper: &Bound<'_, PyAny>,
        gravity: &Bound<'_, PyAny>,
        return_attention: bool,
    ) -> PyResult<PyPrediction> {
        let (out, unbatched) = self
            .encoder
            .get()
            .encode_images(py, images, &self.prep, false)?;
        let tokens = output(py, out, unbatched, false);
        self.decoder
            .get()
            .predict(py, tokens.bind(py), gripper, gravity, return_attention)
    }

    fn __repr__(&self, py: Python<'_>) -> String {
        format!(
            "ZeroTouch(encoder={}, decoder={})",
            self.encoder.get().__repr__(),
            self.decoder
                .bind(py)
                .repr()
                .map(|r| r.to_string())
                .unwrap_or_default()
        )
    }
}

/// Add the encoder classes (and the patch-count bound) to the extension module.
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("MAX_TOKENS", crate::vision::MAX_TOKENS)?;
    m.add_class::<PyVisualEncoder>()?;
    m.add_class::<PyEncoderOutput>()?;
    m.add_class::<PyZeroTouch>()?;
    Ok(())
}
