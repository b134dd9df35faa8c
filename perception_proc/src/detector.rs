//! The car detector: YOLO ONNX exports, letterboxed input, car-class NMS.
//!
//! Input: one float tensor `1x3xSxS` (or `1x3xHxW`), RGB in `[0, 1]`, the whole frame
//! letterboxed (aspect ratio kept, centred, padded with gray 114), as the Ultralytics and
//! YOLOv5 exporters expect. Output layouts read (the first output):
//!
//! | layout | shape | row / column content | score |
//! |---|---|---|---|
//! | [`YoloLayout::V5`] (YOLOv5, YOLOv7) | `1 x N x (5 + C)` | `cx, cy, w, h, objectness, C class scores` | objectness x class score |
//! | [`YoloLayout::V8`] (YOLOv8, YOLO11, Ultralytics default) | `1 x (4 + C) x N` | `cx, cy, w, h, C class scores` (channels first) | class score |
//! | [`YoloLayout::EndToEnd`] (YOLOv10, `nms=True` exports) | `1 x N x 6` | `x1, y1, x2, y2, score, class` | score |
//!
//! Boxes are in letterboxed input pixels (0 at the input's left edge). Auto-detection of a
//! rank-3 output `1 x A x B`: `A < B` is V8 (`C = A - 4`), otherwise V5 (`C = B - 5`);
//! EndToEnd must be asked for. The car class is looked up as `car` in the Ultralytics `names`
//! metadata when present, else COCO's index 2. NMS is greedy, IoU threshold 0.45 by default.

use std::path::Path;

use opencv::core::Mat;
use opencv::prelude::*;
use ort::value::{TensorElementType, TensorRef};

use crate::description::{car_class_from_names, MAX_INPUT_SIDE};
use crate::geometry::{BoxPx, CropTransform};
use crate::model::{self, LoadedModel, ModelError, SessionOptions};
use crate::runtime::Runtime;

const CONTRACT: &str = "YOLO detector (input 1x3xHxW float, output 1xNx(5+C), 1x(4+C)xN or 1xNx6)";

/// COCO's class index for cars.
pub const COCO_CAR_CLASS: usize = 2;

/// How the detector's output is laid out (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum YoloLayout {
    /// `1 x N x (5 + C)` with objectness (YOLOv5, YOLOv7).
    V5,
    /// `1 x (4 + C) x N`, no objectness (YOLOv8, YOLO11).
    V8,
    /// `1 x N x 6`: corners, score, class (YOLOv10 and NMS-included exports).
    EndToEnd,
}

impl std::str::FromStr for YoloLayout {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "v5" | "yolov5" | "v7" | "yolov7" => Ok(Self::V5),
            "v8" | "yolov8" | "v11" | "yolo11" => Ok(Self::V8),
            "e2e" | "end2end" | "endtoend" | "v10" | "yolov10" => Ok(Self::EndToEnd),
            _ => Err(format!("unknown YOLO layout {s:?} (v5, v8 or e2e)")),
        }
    }
}

/// Detector settings.
#[derive(Clone, Debug, PartialEq)]
pub struct DetectorConfig {
    /// Output layout; `None` detects it from the output shape.
    pub layout: Option<YoloLayout>,
    /// Class index of cars; `None` looks up `car` in the model's `names` metadata, else 2.
    pub car_class: Option<usize>,
    /// Minimum score, in `[0, 1]`.
    pub score_threshold: f32,
    /// IoU above which the lower-scoring of two boxes is suppressed.
    pub iou_threshold: f32,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            layout: None,
            car_class: None,
            score_threshold: 0.25,
            iou_threshold: 0.45,
        }
    }
}

/// One car detection in full-image pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    /// The box (edges, pixel-centre convention: the full image is `-0.5 .. w - 0.5`).
    pub bbox: BoxPx,
    /// The score, in `[0, 1]`.
    pub score: f32,
}

/// A loaded detector.
pub struct Detector {
    model: LoadedModel,
    config: DetectorConfig,
    layout: YoloLayout,
    car_class: usize,
    num_classes: usize,
    input_width: u32,
    input_height: u32,
    input: Vec<f32>,
    letterboxed: Mat,
}

impl std::fmt::Debug for Detector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Detector")
            .field("path", &self.model.path)
            .field("layout", &self.layout)
            .field("car_class", &self.car_class)
            .finish_non_exhaustive()
    }
}

impl Detector {
    /// Loads and checks a detector.
    pub fn load(
        runtime: &Runtime,
        path: &Path,
        options: SessionOptions,
        config: DetectorConfig,
    ) -> Result<Self, ModelError> {
        let model = model::load(runtime, path, options)?;
        let contract_err = |problem: String| ModelError::Contract {
            path: path.to_path_buf(),
            contract: CONTRACT,
            problem,
        };
        if !(0.0..=1.0).contains(&config.score_threshold)
            || !(0.0..=1.0).contains(&config.iou_threshold)
        {
            return Err(ModelError::Description {
                path: path.to_path_buf(),
                problem: "score and IoU thresholds must be in [0, 1]".into(),
            });
        }
        let inputs = model.session.inputs();
        if inputs.len() != 1 {
            return Err(contract_err(format!("{} inputs, expected 1", inputs.len())));
        }
        let (ty, dims) = model::tensor_info(inputs[0].dtype())
            .ok_or_else(|| contract_err("the input is not a tensor".into()))?;
        if ty != TensorElementType::Float32
            || dims.len() != 4
            || dims[1] != 3
            || (dims[0] > 0 && dims[0] != 1)
        {
            return Err(contract_err(format!(
                "input {ty:?} {dims:?}, expected float32 [1, 3, H, W]"
            )));
        }
        let (input_width, input_height) = input_size(dims[3], dims[2]).map_err(&contract_err)?;

        let outputs = model.session.outputs();
        let first = outputs
            .first()
            .ok_or_else(|| contract_err("no output".into()))?;
        let (ty, odims) = model::tensor_info(first.dtype())
            .ok_or_else(|| contract_err("the output is not a tensor".into()))?;
        if ty != TensorElementType::Float32 || odims.len() != 3 || odims[1] <= 0 || odims[2] <= 0 {
            return Err(contract_err(format!(
                "output {ty:?} {odims:?}, expected float32 [1, A, B] with static A and B"
            )));
        }
        let (a, b) = (odims[1] as usize, odims[2] as usize);
        let layout = config.layout.unwrap_or(if a < b {
            YoloLayout::V8
        } else {
            YoloLayout::V5
        });
        let num_classes = match layout {
            YoloLayout::V8 if a > 4 => a - 4,
            YoloLayout::V5 if b > 5 => b - 5,
            YoloLayout::EndToEnd if b == 6 => 0,
            _ => {
                return Err(contract_err(format!(
                    "output {odims:?} does not fit the {layout:?} layout"
                )));
            }
        };
        let car_class = config
            .car_class
            .or_else(|| {
                model
                    .metadata
                    .get("names")
                    .and_then(|n| car_class_from_names(n))
            })
            .unwrap_or(COCO_CAR_CLASS);
        if layout != YoloLayout::EndToEnd && car_class >= num_classes {
            return Err(contract_err(format!(
                "car class {car_class} but the model has {num_classes} classes"
            )));
        }
        Ok(Self {
            model,
            config,
            layout,
            car_class,
            num_classes,
            input_width,
            input_height,
            input: vec![0.0; 3 * input_width as usize * input_height as usize],
            letterboxed: Mat::default(),
        })
    }

    /// The layout in use.
    pub fn layout(&self) -> YoloLayout {
        self.layout
    }

    /// The car class index in use.
    pub fn car_class(&self) -> usize {
        self.car_class
    }

    /// Input size `(width, height)`.
    pub fn input_size(&self) -> (u32, u32) {
        (self.input_width, self.input_height)
    }

    /// Cars in an 8-bit BGR image, after NMS, highest score first.
    pub fn detect(&mut self, image: &Mat) -> Result<Vec<Detection>, ModelError> {
        model::check_bgr(image)?;
        let (w, h) = (image.cols().max(0) as u32, image.rows().max(0) as u32);
        let lb = CropTransform::letterbox(w, h, self.input_width, self.input_height).ok_or_else(
            || ModelError::Description {
                path: self.model.path.clone(),
                problem: format!("cannot letterbox a {w}x{h} image"),
            },
        )?;
        model::warp(
            image,
            lb.affine_matrix(),
            self.input_width,
            self.input_height,
            114.0,
            &mut self.letterboxed,
        )?;
        model::bgr_to_planar_rgb(
            self.letterboxed.data_bytes()?,
            self.input_width as usize,
            self.input_height as usize,
            [0.0; 3],
            [1.0; 3],
            &mut self.input,
        );
        let path = self.model.path.clone();
        let run_err = |reason: String| ModelError::Run {
            path: path.clone(),
            reason,
        };
        let shape = [
            1usize,
            3,
            self.input_height as usize,
            self.input_width as usize,
        ];
        let tensor = TensorRef::from_array_view((shape, self.input.as_slice()))
            .map_err(|e| run_err(e.to_string()))?;
        let outputs = self
            .model
            .session
            .run(ort::inputs![tensor])
            .map_err(|e| run_err(e.to_string()))?;
        let (oshape, data) = outputs[0]
            .try_extract_tensor::<f32>()
            .map_err(|e| run_err(e.to_string()))?;
        if oshape.len() != 3 || oshape[0] != 1 {
            return Err(ModelError::OutputShape {
                path,
                expected: vec![1, -1, -1],
                found: oshape.to_vec(),
            });
        }
        let (a, b) = (oshape[1] as usize, oshape[2] as usize);
        let candidates = decode_yolo(
            data,
            a,
            b,
            self.layout,
            self.num_classes,
            self.car_class,
            self.config.score_threshold,
        )
        .ok_or_else(|| ModelError::OutputShape {
            path: path.clone(),
            expected: vec![1, -1, -1],
            found: oshape.to_vec(),
        })?;
        let kept = nms(candidates, self.config.iou_threshold);
        Ok(kept
            .into_iter()
            .map(|(b, score)| {
                // Input edge coordinates (0 at the left edge) to the pixel-centre convention,
                // then through the letterbox back to the image.
                let (x0, y0) = lb.input_to_image(b.x_min - 0.5, b.y_min - 0.5);
                let (x1, y1) = lb.input_to_image(b.x_max - 0.5, b.y_max - 0.5);
                Detection {
                    bbox: BoxPx {
                        x_min: x0,
                        y_min: y0,
                        x_max: x1,
                        y_max: y1,
                    },
                    score,
                }
            })
            .collect())
    }
}

/// The detector's input size from its declared width and height: a dynamic side (0 or
/// negative in ONNX) is the exports' default 640; a declared side must be at most
/// [`MAX_INPUT_SIDE`] (the input buffer is allocated from it).
pub fn input_size(width: i64, height: i64) -> Result<(u32, u32), String> {
    let side = |d: i64, what: &str| -> Result<u32, String> {
        if d <= 0 {
            return Ok(640);
        }
        u32::try_from(d)
            .ok()
            .filter(|&v| v <= MAX_INPUT_SIDE)
            .ok_or_else(|| format!("input {what} {d} is larger than {MAX_INPUT_SIDE}"))
    };
    Ok((side(width, "width")?, side(height, "height")?))
}

/// Car candidates (input-pixel edge boxes and scores) from a raw output `1 x a x b`;
/// `None` when the shape does not fit the layout.
pub fn decode_yolo(
    data: &[f32],
    a: usize,
    b: usize,
    layout: YoloLayout,
    num_classes: usize,
    car_class: usize,
    score_threshold: f32,
) -> Option<Vec<(BoxPx, f32)>> {
    if data.len() != a * b {
        return None;
    }
    let cxcywh = |cx: f32, cy: f32, w: f32, h: f32| BoxPx {
        x_min: (cx - 0.5 * w) as f64,
        y_min: (cy - 0.5 * h) as f64,
        x_max: (cx + 0.5 * w) as f64,
        y_max: (cy + 0.5 * h) as f64,
    };
    let mut out = Vec::new();
    match layout {
        YoloLayout::V8 => {
            if a != 4 + num_classes || car_class >= num_classes {
                return None;
            }
            let at = |row: usize, i: usize| data[row * b + i];
            for i in 0..b {
                let score = at(4 + car_class, i);
                if score >= score_threshold && score.is_finite() {
                    out.push((
                        cxcywh(at(0, i), at(1, i), at(2, i), at(3, i)),
                        score.min(1.0),
                    ));
                }
            }
        }
        YoloLayout::V5 => {
            if b != 5 + num_classes || car_class >= num_classes {
                return None;
            }
            for row in data.chunks_exact(b) {
                let score = row[4] * row[5 + car_class];
                if score >= score_threshold && score.is_finite() {
                    out.push((cxcywh(row[0], row[1], row[2], row[3]), score.min(1.0)));
                }
            }
        }
        YoloLayout::EndToEnd => {
            if b != 6 {
                return None;
            }
            for row in data.chunks_exact(6) {
                if row[5].round() as i64 == car_class as i64
                    && row[4] >= score_threshold
                    && row[4].is_finite()
                {
                    out.push((
                        BoxPx {
                            x_min: row[0] as f64,
                            y_min: row[1] as f64,
                            x_max: row[2] as f64,
                            y_max: row[3] as f64,
                        },
                        row[4].min(1.0),
                    ));
                }
            }
        }
    }
    out.retain(|(b, _)| b.is_valid());
    Some(out)
}

/// Greedy non-maximum suppression: highest score first, dropping boxes whose IoU with a
/// kept box exceeds `iou_threshold`.
pub fn nms(mut boxes: Vec<(BoxPx, f32)>, iou_threshold: f32) -> Vec<(BoxPx, f32)> {
    boxes.sort_by(|x, y| y.1.total_cmp(&x.1));
    let mut kept: Vec<(BoxPx, f32)> = Vec::new();
    for (b, s) in boxes {
        if kept.iter().all(|(k, _)| k.iou(&b) <= iou_threshold as f64) {
            kept.push((b, s));
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn declared_input_sizes_are_bounded_and_dynamic_ones_default() {
        assert_eq!(input_size(640, 480), Ok((640, 480)));
        assert_eq!(input_size(-1, 0), Ok((640, 640)));
        assert_eq!(
            input_size(MAX_INPUT_SIDE as i64, 1),
            Ok((MAX_INPUT_SIDE, 1))
        );
        // Too large, or a side that a cast to u32 would have wrapped to 640.
        for (w, h) in [
            (MAX_INPUT_SIDE as i64 + 1, 640),
            (640, (1 << 32) + 640),
            (i64::MAX, i64::MAX),
        ] {
            let e = input_size(w, h).expect_err("too large");
            assert!(e.contains("larger than 4096"), "{e}");
        }
    }

    #[test]
    fn nms_keeps_the_best_of_overlapping_boxes() {
        let b = |x: f64, s: f32| {
            (
                BoxPx {
                    x_min: x,
                    y_min: 0.0,
                    x_max: x + 10.0,
                    y_max: 10.0,
                },
                s,
            )
        };
        let kept = nms(vec![b(1.0, 0.5), b(0.0, 0.9), b(50.0, 0.3)], 0.45);
        assert_eq!(kept, vec![b(0.0, 0.9), b(50.0, 0.3)]);
    }

    #[test]
    fn layouts_decode_the_same_box() {
        // One car (class 1 of 2) at cx 50, cy 40, w 20, h 10, score 0.8; one class-0 box.
        let v8 = [
            50.0, 10.0, // cx
            40.0, 10.0, // cy
            20.0, 4.0, // w
            10.0, 4.0, // h
            0.1, 0.9, // class 0
            0.8, 0.0, // class 1
        ];
        let v5 = [
            50.0, 40.0, 20.0, 10.0, 1.0, 0.1, 0.8, 10.0, 10.0, 4.0, 4.0, 1.0, 0.9, 0.0,
        ];
        let e2e = [
            40.0, 35.0, 60.0, 45.0, 0.8, 1.0, 8.0, 8.0, 12.0, 12.0, 0.9, 0.0,
        ];
        let want = BoxPx {
            x_min: 40.0,
            y_min: 35.0,
            x_max: 60.0,
            y_max: 45.0,
        };
        for (data, a, b, layout) in [
            (&v8[..], 6, 2, YoloLayout::V8),
            (&v5[..], 2, 7, YoloLayout::V5),
            (&e2e[..], 2, 6, YoloLayout::EndToEnd),
        ] {
            let got = decode_yolo(data, a, b, layout, 2, 1, 0.25).unwrap();
            assert_eq!(got.len(), 1, "{layout:?}");
            assert_eq!(got[0].0, want, "{layout:?}");
            assert!((got[0].1 - 0.8).abs() < 1e-6);
        }
        assert!(decode_yolo(&v8, 6, 2, YoloLayout::V5, 2, 1, 0.25).is_none());
    }
}
