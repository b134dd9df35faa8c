//! The keypoint model: the stacked-hourglass contract.
//!
//! - **Input**: one float tensor `1x3xHxW`, RGB, each value `(v / 255 - mean[c]) / std[c]`
//!   where `v` is the 8-bit channel value; the crop is a similarity warp (bilinear, zero
//!   padding outside the image) of the region around the car box, `crop_margin` times
//!   larger than the box, with the input's aspect ratio.
//! - **Output**: heatmaps `1xKxhxw`, one per keypoint in the category's order. A model with
//!   several outputs (one per hourglass stack) is read from its **last** output, or from the
//!   output named by `heatmap_output`. Heatmap cell `j` covers input pixels
//!   `s*j .. s*j + s - 1` with stride `s = W / w`.
//! - **Description**: `K`, `H`, `W`, `h`, `w` come from the model's declared shapes; the
//!   rest (and any dimension the model leaves dynamic) from the model's metadata
//!   (`metadata_props`) or a sidecar JSON next to it (`model.json` or `model.onnx.json`,
//!   which wins over metadata). Keys: `keypoint_names` (comma-separated in metadata, a list
//!   in JSON), `input_mean`, `input_std` (three numbers; default 0,0,0 and 1,1,1),
//!   `crop_margin` (default 1.25), `heatmap_output`, `input_width`, `input_height`,
//!   `heatmap_width`, `heatmap_height`.
//!
//! Decoding: [`crate::decode`] finds each peak with sub-cell refinement; the peak maps back
//! through the heatmap stride and the crop transform to full-image pixels. Confidence is the
//! peak value clamped to `[0, 1]`. Keypoints below the threshold keep their coordinates and
//! get `LOW_CONFIDENCE`; keypoints that land outside the image (in the crop's padding) or
//! whose heatmap has no finite value are reported without `DETECTED`.

use std::path::{Path, PathBuf};

use opencv::core::Mat;
use opencv::prelude::*;
use ort::value::{TensorElementType, TensorRef};
use shm_schemas::{keypoint_flags, Keypoint};

use crate::description::{
    check_car_names, describe_keypoint_model, DeclaredTensor, Sidecar, TensorShape,
};

use crate::decode::decode_heatmaps;
use crate::geometry::{heatmap_to_input, CropTransform};
use crate::model::{self, LoadedModel, ModelError, SessionOptions};
use crate::runtime::Runtime;

pub use crate::description::{KeypointModelSpec, DEFAULT_CROP_MARGIN};

/// Heatmaps of one inference, `[channels][height][width]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Heatmaps {
    /// Keypoints.
    pub channels: usize,
    /// Cells per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Values, row-major per channel.
    pub data: Vec<f32>,
}

/// A loaded keypoint model with its input buffer.
pub struct KeypointModel {
    model: LoadedModel,
    spec: KeypointModelSpec,
    output_index: usize,
    input: Vec<f32>,
    crop: Mat,
}

impl std::fmt::Debug for KeypointModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KeypointModel")
            .field("path", &self.model.path)
            .field("spec", &self.spec)
            .finish_non_exhaustive()
    }
}

fn sidecar_paths(path: &Path) -> [PathBuf; 2] {
    let mut with_json = path.as_os_str().to_owned();
    with_json.push(".json");
    [path.with_extension("json"), PathBuf::from(with_json)]
}

fn read_sidecar(path: &Path) -> Result<Sidecar, ModelError> {
    for p in sidecar_paths(path) {
        if p.is_file() {
            let text = std::fs::read_to_string(&p).map_err(|e| ModelError::Description {
                path: path.to_path_buf(),
                problem: format!("cannot read {p:?}: {e}"),
            })?;
            return Sidecar::parse(&text).map_err(|e| ModelError::Description {
                path: path.to_path_buf(),
                problem: format!("{p:?}: {e}"),
            });
        }
    }
    Ok(Sidecar::default())
}

impl KeypointModel {
    /// Loads and checks a keypoint model.
    pub fn load(
        runtime: &Runtime,
        path: &Path,
        options: SessionOptions,
    ) -> Result<Self, ModelError> {
        let sidecar = read_sidecar(path)?;
        let model = model::load(runtime, path, options)?;
        let declared = |name: &str, dtype: &ort::value::ValueType| DeclaredTensor {
            name: name.to_string(),
            shape: model::tensor_info(dtype).map(|(ty, dims)| TensorShape {
                float32: ty == TensorElementType::Float32,
                element_type: format!("{ty:?}"),
                dims,
            }),
        };
        let inputs: Vec<DeclaredTensor> = model
            .session
            .inputs()
            .iter()
            .map(|i| declared(i.name(), i.dtype()))
            .collect();
        let outputs: Vec<DeclaredTensor> = model
            .session
            .outputs()
            .iter()
            .map(|o| declared(o.name(), o.dtype()))
            .collect();
        let (spec, output_index) =
            describe_keypoint_model(&sidecar, &model.metadata, &inputs, &outputs)
                .map_err(|e| model::description_error(path, e))?;
        let (input_width, input_height) = (spec.input_width, spec.input_height);
        let input = vec![0.0; 3 * input_width as usize * input_height as usize];
        Ok(Self {
            model,
            spec,
            output_index,
            input,
            crop: Mat::default(),
        })
    }

    /// What the model expects and produces.
    pub fn spec(&self) -> &KeypointModelSpec {
        &self.spec
    }

    /// The model file.
    pub fn path(&self) -> &Path {
        &self.model.path
    }

    /// The crop transform for a car box in an image (see [`CropTransform::for_box`]).
    pub fn crop_for(&self, bbox: &crate::geometry::BoxPx) -> Option<CropTransform> {
        CropTransform::for_box(
            bbox,
            self.spec.crop_margin,
            self.spec.input_width,
            self.spec.input_height,
        )
    }

    /// Warps the crop out of `image` (8-bit BGR) and normalises it into the input buffer.
    pub fn preprocess(&mut self, image: &Mat, crop: &CropTransform) -> Result<(), ModelError> {
        model::check_bgr(image)?;
        model::warp(
            image,
            crop.affine_matrix(),
            self.spec.input_width,
            self.spec.input_height,
            0.0,
            &mut self.crop,
        )?;
        let bytes = self.crop.data_bytes()?;
        model::bgr_to_planar_rgb(
            bytes,
            self.spec.input_width as usize,
            self.spec.input_height as usize,
            self.spec.mean,
            self.spec.std,
            &mut self.input,
        );
        Ok(())
    }

    /// The last preprocessed input (planar RGB, normalised), for inspection.
    pub fn input(&self) -> &[f32] {
        &self.input
    }

    /// Runs the model on the preprocessed input.
    pub fn infer(&mut self) -> Result<Heatmaps, ModelError> {
        let path = self.model.path.clone();
        let run_err = |reason: String| ModelError::Run {
            path: path.clone(),
            reason,
        };
        let shape = [
            1usize,
            3,
            self.spec.input_height as usize,
            self.spec.input_width as usize,
        ];
        let tensor = TensorRef::from_array_view((shape, self.input.as_slice()))
            .map_err(|e| run_err(e.to_string()))?;
        let outputs = self
            .model
            .session
            .run(ort::inputs![tensor])
            .map_err(|e| run_err(e.to_string()))?;
        let (oshape, data) = outputs[self.output_index]
            .try_extract_tensor::<f32>()
            .map_err(|e| run_err(e.to_string()))?;
        let expected = vec![
            1,
            self.spec.num_keypoints as i64,
            self.spec.heatmap_height as i64,
            self.spec.heatmap_width as i64,
        ];
        if oshape.to_vec() != expected {
            return Err(ModelError::OutputShape {
                path,
                expected,
                found: oshape.to_vec(),
            });
        }
        Ok(Heatmaps {
            channels: self.spec.num_keypoints,
            width: self.spec.heatmap_width as usize,
            height: self.spec.heatmap_height as usize,
            data: data.to_vec(),
        })
    }

    /// Decodes heatmaps into keypoints in full-image pixels (see the module docs for flags).
    pub fn decode(
        &self,
        heatmaps: &Heatmaps,
        crop: &CropTransform,
        image_width: u32,
        image_height: u32,
        confidence_threshold: f32,
    ) -> Vec<Keypoint> {
        decode_keypoints(
            heatmaps,
            crop,
            image_width,
            image_height,
            confidence_threshold,
        )
    }
}

/// Checks that a keypoint model's outputs are the car category's keypoints: as many
/// heatmaps as `firmware_core::category::CAR_KEYPOINT_NAMES`, named the same, in the same
/// order (the servo reads keypoint `i` as the category's keypoint `i`).
pub fn check_car_keypoints(path: &Path, names: &[String]) -> Result<(), ModelError> {
    check_car_names(names).map_err(|e| model::description_error(path, e))
}

/// Decodes heatmaps into keypoints in full-image pixels: sub-cell peaks, through the
/// heatmap stride (input size / heatmap size) and `crop` back to the image.
pub fn decode_keypoints(
    heatmaps: &Heatmaps,
    crop: &CropTransform,
    image_width: u32,
    image_height: u32,
    confidence_threshold: f32,
) -> Vec<Keypoint> {
    let stride_x = crop.input_width as f64 / heatmaps.width as f64;
    let stride_y = crop.input_height as f64 / heatmaps.height as f64;
    let peaks = decode_heatmaps(
        &heatmaps.data,
        heatmaps.channels,
        heatmaps.width,
        heatmaps.height,
    );
    let plane = heatmaps.width * heatmaps.height;
    (0..heatmaps.channels)
        .map(|k| {
            let peak = match &peaks {
                Ok(p) => Ok(p[k]),
                // One bad channel must not hide the others: decode per channel.
                // (A data length that does not match the dimensions decodes nothing.)
                Err(_) => match heatmaps.data.get(k * plane..(k + 1) * plane) {
                    Some(h) if heatmaps.data.len() == heatmaps.channels * plane => {
                        crate::decode::decode_heatmap(h, heatmaps.width, heatmaps.height)
                    }
                    _ => Err(crate::decode::DecodeError::WrongLength {
                        expected: heatmaps.channels * plane,
                        found: heatmaps.data.len(),
                    }),
                },
            };
            let Ok(peak) = peak else {
                return Keypoint {
                    u_px: 0.0,
                    v_px: 0.0,
                    confidence: 0.0,
                    flags: keypoint_flags::LOW_CONFIDENCE,
                };
            };
            let (xi, yi) = heatmap_to_input(peak.x, peak.y, stride_x, stride_y);
            let (u, v) = crop.input_to_image(xi, yi);
            let confidence = peak.peak.clamp(0.0, 1.0);
            let inside =
                u >= 0.0 && v >= 0.0 && u <= image_width as f64 && v <= image_height as f64;
            let mut flags = if inside && u.is_finite() && v.is_finite() {
                keypoint_flags::DETECTED
            } else {
                0
            };
            // NaN confidence (a NaN peak) counts as low.
            if confidence.is_nan() || confidence < confidence_threshold || flags == 0 {
                flags |= keypoint_flags::LOW_CONFIDENCE;
            }
            Keypoint {
                u_px: u,
                v_px: v,
                confidence,
                flags,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::decode::gaussian_heatmap;

    fn crop() -> CropTransform {
        CropTransform::letterbox(256, 256, 256, 256).unwrap()
    }

    #[test]
    fn bad_heatmaps_decode_to_undetected_keypoints() {
        let mut data = gaussian_heatmap(64, 64, 10.0, 20.0, 1.5, 0.9);
        data.extend(vec![f32::NAN; 64 * 64]);
        let h = Heatmaps {
            channels: 2,
            width: 64,
            height: 64,
            data,
        };
        let k = decode_keypoints(&h, &crop(), 256, 256, 0.3);
        // Identity crop, stride 4: cell (10, 20) is pixel (41.5, 81.5).
        assert!((k[0].u_px - 41.5).abs() < 1e-3 && (k[0].v_px - 81.5).abs() < 1e-3);
        assert!(k[0].is_usable());
        assert_eq!(k[1].flags, keypoint_flags::LOW_CONFIDENCE);

        let short = Heatmaps {
            channels: 3,
            width: 64,
            height: 64,
            data: vec![0.5; 100],
        };
        let k = decode_keypoints(&short, &crop(), 256, 256, 0.3);
        assert_eq!(k.len(), 3);
        assert!(k.iter().all(|k| k.flags & keypoint_flags::DETECTED == 0));

        let empty = Heatmaps {
            channels: 2,
            width: 0,
            height: 64,
            data: vec![],
        };
        let k = decode_keypoints(&empty, &crop(), 256, 256, 0.3);
        assert!(k.iter().all(|k| k.flags & keypoint_flags::DETECTED == 0));
    }
}
