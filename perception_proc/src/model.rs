//! What the keypoint model and the detector share: opening an ONNX session with a clear
//! error for every way a model file can be wrong, reading tensor shapes and metadata.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use ort::session::Session;
use ort::value::{TensorElementType, ValueType};

use crate::description::DescriptionError;
use crate::runtime::Runtime;

/// Why a model could not be loaded or run.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The model file does not exist.
    #[error("model file {path:?} does not exist")]
    NotFound {
        /// The path.
        path: PathBuf,
    },
    /// ONNX Runtime could not parse or initialise the model (corrupt or unsupported file).
    #[error(
        "ONNX Runtime could not load model {path:?} (corrupt or not an ONNX model?): {reason}"
    )]
    Load {
        /// The path.
        path: PathBuf,
        /// ONNX Runtime's message.
        reason: String,
    },
    /// The model's inputs or outputs do not follow the expected contract.
    #[error("model {path:?} does not fit the {contract} contract: {problem}")]
    Contract {
        /// The path.
        path: PathBuf,
        /// The contract, in words.
        contract: &'static str,
        /// What is wrong.
        problem: String,
    },
    /// A keypoint model whose heatmap count is not the car category's keypoint count.
    #[error(
        "keypoint model {path:?} outputs {found} heatmaps, the car category has {expected} \
         keypoints ({order})",
        order = car_keypoint_order()
    )]
    KeypointCount {
        /// The path.
        path: PathBuf,
        /// Heatmaps the model outputs.
        found: usize,
        /// Keypoints of the car category.
        expected: usize,
    },
    /// A keypoint model whose `keypoint_names` are not the car category's, in order.
    #[error(
        "keypoint model {path:?} names keypoint {index} {found:?}, the car category's is \
         {expected:?}: keypoint_names must list the car keypoints in this order: {order}",
        order = car_keypoint_order()
    )]
    KeypointNames {
        /// The path.
        path: PathBuf,
        /// First position (0-based) where the names differ.
        index: usize,
        /// The model's name there.
        found: String,
        /// The category's name there.
        expected: &'static str,
    },
    /// A sidecar JSON or metadata entry is malformed.
    #[error("model description for {path:?} is invalid: {problem}")]
    Description {
        /// The model path.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// Inference failed.
    #[error("inference with {path:?} failed: {reason}")]
    Run {
        /// The path.
        path: PathBuf,
        /// ONNX Runtime's message.
        reason: String,
    },
    /// The model produced a tensor of an unexpected shape at run time.
    #[error("model {path:?} produced output of shape {found:?}, expected {expected:?}")]
    OutputShape {
        /// The path.
        path: PathBuf,
        /// The shape declared or expected.
        expected: Vec<i64>,
        /// The shape produced.
        found: Vec<i64>,
    },
    /// The image handed to a model is not 8-bit 3-channel BGR (or is empty).
    #[error("model input image must be 8-bit BGR and non-empty, got OpenCV type {typ} ({width}x{height})")]
    BadImage {
        /// OpenCV type code.
        typ: i32,
        /// Width.
        width: i32,
        /// Height.
        height: i32,
    },
    /// OpenCV failed while preparing the input.
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
}

/// The car category's keypoint names, comma-separated, for error messages.
fn car_keypoint_order() -> String {
    firmware_core::category::CAR_KEYPOINT_NAMES.join(",")
}

/// A loaded model: the session plus what was read from the file.
pub(crate) struct LoadedModel {
    pub session: Session,
    pub path: PathBuf,
    pub metadata: HashMap<String, String>,
}

/// Execution settings for a model.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SessionOptions {
    /// Threads ONNX Runtime uses inside one operator (0: ONNX Runtime's default, one per core).
    pub intra_threads: usize,
    /// Let idle intra-op threads spin-wait for work (ONNX Runtime's default). Spinning cuts
    /// latency on an idle machine and wastes cores that other processes (the servo) need.
    pub intra_spinning: bool,
}

impl Default for SessionOptions {
    fn default() -> Self {
        Self {
            intra_threads: 1,
            intra_spinning: true,
        }
    }
}

pub(crate) fn load(
    runtime: &Runtime,
    path: &Path,
    options: SessionOptions,
) -> Result<LoadedModel, ModelError> {
    if !path.is_file() {
        return Err(ModelError::NotFound {
            path: path.to_path_buf(),
        });
    }
    let load_err = |reason: String| ModelError::Load {
        path: path.to_path_buf(),
        reason,
    };
    let mut builder =
        Session::builder(runtime.environment()).map_err(|e| load_err(e.to_string()))?;
    if options.intra_threads > 0 {
        builder = builder
            .with_intra_threads(options.intra_threads)
            .map_err(|e| load_err(e.to_string()))?;
    }
    builder = builder
        .with_inter_threads(1)
        .map_err(|e| load_err(e.to_string()))?;
    if !options.intra_spinning {
        builder = builder
            .with_intra_op_spinning(false)
            .map_err(|e| load_err(e.to_string()))?;
    }
    let session = builder
        .commit_from_file(path)
        .map_err(|e| load_err(e.to_string()))?;
    let mut metadata = HashMap::new();
    if let Ok(meta) = session.metadata() {
        if let Ok(keys) = meta.custom_keys() {
            for k in keys {
                if let Some(v) = meta.custom(&k) {
                    metadata.insert(k, v);
                }
            }
        }
    }
    Ok(LoadedModel {
        session,
        path: path.to_path_buf(),
        metadata,
    })
}

/// Element type and dims (`-1` for dynamic) of a tensor outlet; `None` for non-tensors.
pub(crate) fn tensor_info(dtype: &ValueType) -> Option<(TensorElementType, Vec<i64>)> {
    match dtype {
        ValueType::Tensor { ty, shape, .. } => Some((*ty, shape.to_vec())),
        _ => None,
    }
}

/// A description error of the model at `path`.
pub(crate) fn description_error(path: &Path, e: DescriptionError) -> ModelError {
    let path = path.to_path_buf();
    match e {
        DescriptionError::Contract { contract, problem } => ModelError::Contract {
            path,
            contract,
            problem,
        },
        DescriptionError::KeypointCount { found, expected } => ModelError::KeypointCount {
            path,
            found,
            expected,
        },
        DescriptionError::KeypointNames {
            index,
            found,
            expected,
        } => ModelError::KeypointNames {
            path,
            index,
            found,
            expected,
        },
        DescriptionError::Description { problem } => ModelError::Description { path, problem },
    }
}

/// Writes an 8-bit BGR image (continuous, `width * height * 3` bytes) into a planar RGB
/// float buffer as `(value / 255 - mean[c]) / std[c]`.
pub(crate) fn bgr_to_planar_rgb(
    bgr: &[u8],
    width: usize,
    height: usize,
    mean: [f32; 3],
    std: [f32; 3],
    out: &mut [f32],
) {
    let plane = width * height;
    debug_assert_eq!(bgr.len(), plane * 3);
    debug_assert_eq!(out.len(), plane * 3);
    let scale = [
        1.0 / (255.0 * std[0]),
        1.0 / (255.0 * std[1]),
        1.0 / (255.0 * std[2]),
    ];
    let bias = [-mean[0] / std[0], -mean[1] / std[1], -mean[2] / std[2]];
    let (r, rest) = out.split_at_mut(plane);
    let (g, b) = rest.split_at_mut(plane);
    for (i, px) in bgr.chunks_exact(3).enumerate() {
        r[i] = px[2] as f32 * scale[0] + bias[0];
        g[i] = px[1] as f32 * scale[1] + bias[1];
        b[i] = px[0] as f32 * scale[2] + bias[2];
    }
}

/// Warps `image` through the 2x3 affine `matrix` (image to destination pixels) into a
/// `width x height` 8-bit image, bilinear, constant `fill` outside.
/// Checks that `image` is a non-empty 8-bit BGR image.
pub(crate) fn check_bgr(image: &opencv::core::Mat) -> Result<(), ModelError> {
    use opencv::prelude::MatTraitConst;
    if image.typ() != opencv::core::CV_8UC3 || image.empty() {
        return Err(ModelError::BadImage {
            typ: image.typ(),
            width: image.cols(),
            height: image.rows(),
        });
    }
    Ok(())
}

pub(crate) fn warp(
    image: &opencv::core::Mat,
    matrix: [[f64; 3]; 2],
    width: u32,
    height: u32,
    fill: f64,
    out: &mut opencv::core::Mat,
) -> Result<(), opencv::Error> {
    use opencv::core::{Mat, Scalar, Size};
    let m = Mat::from_slice_2d(&matrix)?;
    opencv::imgproc::warp_affine(
        image,
        out,
        &m,
        Size::new(width as i32, height as i32),
        opencv::imgproc::INTER_LINEAR,
        opencv::core::BORDER_CONSTANT,
        Scalar::all(fill),
    )
}
