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

use firmware_core::category::{CAR_KEYPOINT_NAMES, CAR_SYMMETRY_PAIRS};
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
    /// With the flip test: the input mirrored left to right.
    flip_input: Option<Vec<f32>>,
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
            flip_input: None,
        })
    }

    /// Turns the flip test on or off (off when loaded): each inference also runs on the
    /// crop mirrored left to right, and its heatmaps, mirrored back and given to each
    /// keypoint's mirror keypoint, are averaged in ([`average_mirrored`]). Twice the
    /// inference time, for a smaller error (a network trained with flipped crops errs
    /// differently on the two).
    pub fn set_flip_test(&mut self, on: bool) {
        self.flip_input = on.then(|| vec![0.0; self.input.len()]);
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

    /// Runs the model on the preprocessed input (and its mirror image, with the flip test).
    pub fn infer(&mut self) -> Result<Heatmaps, ModelError> {
        let mut heatmaps = self.run(None)?;
        if let Some(mut mirrored_input) = self.flip_input.take() {
            let (w, h) = (
                self.spec.input_width as usize,
                self.spec.input_height as usize,
            );
            mirror_rows(&self.input, w, 3 * h, &mut mirrored_input);
            let mirrored = self.run(Some(&mirrored_input));
            self.flip_input = Some(mirrored_input);
            average_mirrored(&mut heatmaps, &mirrored?, &CAR_MIRROR);
        }
        Ok(heatmaps)
    }

    /// One inference on `input` (default: the preprocessed input).
    fn run(&mut self, input: Option<&[f32]>) -> Result<Heatmaps, ModelError> {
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
        let input = input.unwrap_or(&self.input);
        let tensor =
            TensorRef::from_array_view((shape, input)).map_err(|e| run_err(e.to_string()))?;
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

/// Each car keypoint's mirror keypoint, from the category's left/right pairs (every
/// keypoint model loaded has the car category's keypoints, in its order).
const CAR_MIRROR: [usize; CAR_KEYPOINT_NAMES.len()] = {
    let mut m = [0; CAR_KEYPOINT_NAMES.len()];
    let mut i = 0;
    while i < m.len() {
        m[i] = i;
        i += 1;
    }
    let mut p = 0;
    while p < CAR_SYMMETRY_PAIRS.len() {
        let (l, r) = CAR_SYMMETRY_PAIRS[p];
        m[l as usize] = r as usize;
        m[r as usize] = l as usize;
        p += 1;
    }
    m
};

/// `rows` rows of `width` values, each reversed, into `out` (a planar image mirrored left
/// to right: all channels' rows one after the other).
fn mirror_rows(input: &[f32], width: usize, rows: usize, out: &mut [f32]) {
    for (src, dst) in input
        .chunks_exact(width)
        .zip(out.chunks_exact_mut(width))
        .take(rows)
    {
        for (d, s) in dst.iter_mut().zip(src.iter().rev()) {
            *d = *s;
        }
    }
}

/// The flip test's average: `heatmaps` (of the crop) and `mirrored` (of the crop mirrored
/// left to right), whose channel `mirror[k]` mirrored back is keypoint `k`'s. Heatmap cell
/// `x` of the mirrored crop is cell `width - 1 - x` of the crop exactly: the cell
/// convention (cell `x` centred on input pixel `s * (x + 0.5) - 0.5`) is symmetric.
pub fn average_mirrored(heatmaps: &mut Heatmaps, mirrored: &Heatmaps, mirror: &[usize]) {
    let (w, h) = (heatmaps.width, heatmaps.height);
    let plane = w * h;
    if mirrored.width != w
        || mirrored.height != h
        || mirrored.channels != heatmaps.channels
        || mirror.len() != heatmaps.channels
    {
        return;
    }
    for (k, out) in heatmaps.data.chunks_exact_mut(plane).enumerate() {
        let m = mirror[k].min(heatmaps.channels - 1);
        let other = &mirrored.data[m * plane..(m + 1) * plane];
        for (row, other_row) in out.chunks_exact_mut(w).zip(other.chunks_exact(w)) {
            for (v, o) in row.iter_mut().zip(other_row.iter().rev()) {
                *v = 0.5 * (*v + *o);
            }
        }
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

    #[test]
    fn car_keypoints_mirror_left_and_right() {
        let names = CAR_KEYPOINT_NAMES;
        let mirror = CAR_MIRROR;
        for (k, &m) in mirror.iter().enumerate() {
            assert_eq!(mirror[m], k, "mirror of the mirror");
            let (a, b) = (&names[k], &names[m]);
            assert_ne!(a, b, "every car keypoint has a mirror keypoint");
            assert_eq!(a[2..], b[2..]);
        }
    }

    /// Heatmaps of one keypoint per channel at input pixel columns `u` (row 100), in a
    /// 256-pixel crop with 64 cells (stride 4).
    fn heatmaps_at(u: &[f64]) -> Heatmaps {
        let cell = |px: f64| (px + 0.5) / 4.0 - 0.5;
        Heatmaps {
            channels: u.len(),
            width: 64,
            height: 64,
            data: u
                .iter()
                .flat_map(|&u| gaussian_heatmap(64, 64, cell(u), cell(100.0), 1.0, 0.8))
                .collect(),
        }
    }

    #[test]
    fn the_flip_average_lands_between_the_two_estimates() {
        // Keypoint 0 (left) at u = 41.5, keypoint 1 (right) at u = 180.0. The mirrored
        // crop sees keypoint 0's mirror image (channel 1) at 255 - u.
        let mirror = [1usize, 0];
        let truth = [41.5, 180.0];
        let mut h = heatmaps_at(&truth);
        let m = heatmaps_at(&[255.0 - truth[1], 255.0 - truth[0]]);
        average_mirrored(&mut h, &m, &mirror);
        let k = decode_keypoints(&h, &crop(), 256, 256, 0.3);
        // Two estimates that agree: the same keypoints, as confident as either.
        let alone = decode_keypoints(&heatmaps_at(&truth), &crop(), 256, 256, 0.3);
        for ((k, t), a) in k.iter().zip(truth).zip(&alone) {
            assert!((k.u_px - t).abs() < 1e-3, "{} vs {t}", k.u_px);
            assert!((k.v_px - 100.0).abs() < 1e-3);
            assert!((k.confidence - a.confidence).abs() < 1e-6 && k.is_usable());
        }
        // The crop errs by +1.2 px, the mirror by -0.8 px: the average is off by +0.2.
        let mut h = heatmaps_at(&[truth[0] + 1.2, truth[1] + 1.2]);
        let m = heatmaps_at(&[255.0 - (truth[1] - 0.8), 255.0 - (truth[0] - 0.8)]);
        average_mirrored(&mut h, &m, &mirror);
        let k = decode_keypoints(&h, &crop(), 256, 256, 0.3);
        for (k, t) in k.iter().zip(truth) {
            assert!(
                (k.u_px - (t + 0.2)).abs() < 0.1,
                "{} vs {}",
                k.u_px,
                t + 0.2
            );
        }
        // Heatmaps of another size are left as they are.
        let before = heatmaps_at(&truth);
        let mut h = before.clone();
        let small = Heatmaps {
            width: 32,
            ..heatmaps_at(&truth)
        };
        average_mirrored(&mut h, &small, &mirror);
        assert_eq!(h, before);
    }

    #[test]
    fn mirrored_rows_reverse_every_channel_row() {
        let input: Vec<f32> = (0..2 * 3 * 4).map(|v| v as f32).collect();
        let mut out = vec![0.0; input.len()];
        mirror_rows(&input, 4, 6, &mut out);
        assert_eq!(&out[..8], &[3.0, 2.0, 1.0, 0.0, 7.0, 6.0, 5.0, 4.0]);
        let mut twice = vec![0.0; input.len()];
        mirror_rows(&out, 4, 6, &mut twice);
        assert_eq!(twice, input);
    }
}
