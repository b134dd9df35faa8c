//! The annotated video (`crossvs-perception run --video-out`): read back with OpenCV's own
//! reader, it has every written frame at the frame's size, and the detected keypoints are
//! drawn where the pipeline found them (on drawn blobs a known model finds exactly).

mod common;

use common::{blank, draw_blob, model, runtime, scratch, Lcg};
use opencv::core::{Mat, Vec3b};
use opencv::prelude::*;
use opencv::videoio;
use perception_proc::video::AnnotatedVideo;
use perception_proc::{Frame, KeypointModel, Perception, PipelineConfig, SessionOptions};

fn blob_frame(seed: u64, index: u64) -> (Frame, Vec<(f64, f64)>) {
    let mut rng = Lcg(seed);
    let positions: Vec<(f64, f64)> = (0..14)
        .map(|k| {
            let (r, c) = ((k / 4) as f64, (k % 4) as f64);
            (
                128.0 * c + 64.0 + (rng.next() - 0.5) * 40.0,
                128.0 * r + 64.0 + (rng.next() - 0.5) * 40.0,
            )
        })
        .collect();
    let mut image = blank(512, 512, [0.0, 40.0, 0.0]);
    for &(x, y) in &positions {
        draw_blob(&mut image, 2, x, y, 8.0, 250.0);
    }
    let frame = Frame {
        image,
        capture_time_ns: crossvs_clock::monotonic_ns(),
        index,
        stream_time_ms: None,
        camera_id: None,
    };
    (frame, positions)
}

#[test]
fn annotated_video_holds_every_frame_with_the_keypoints_drawn() {
    let rt = runtime();
    let keypoints =
        KeypointModel::load(&rt, &model("kp_blobs"), SessionOptions::default()).unwrap();
    let mut perception = Perception::new(
        keypoints,
        None,
        PipelineConfig {
            tracking: false,
            // the test models' peaks are drawn around 0.3
            confidence_threshold: 0.3,
            ..PipelineConfig::default()
        },
    )
    .unwrap();
    let path = scratch("video").join("annotated.avi");
    let mut video = AnnotatedVideo::new(&path, 10.0);
    let mut found = Vec::new();
    for i in 0..5 {
        let (frame, _) = blob_frame(i + 1, i);
        let result = perception.process(&frame).unwrap();
        video.write(&frame, &result).unwrap();
        found.push(result.frame);
    }
    assert_eq!(video.frames(), 5);
    // A frame of another size cannot join the video.
    let (mut odd, _) = blob_frame(9, 9);
    odd.image = blank(256, 256, [0.0, 0.0, 0.0]);
    let odd_result = perception.process(&odd).unwrap();
    let e = video.write(&odd, &odd_result).expect_err("another size");
    assert!(e.to_string().contains("256x256"), "{e}");
    video.finish().unwrap();

    let mut reader =
        videoio::VideoCapture::from_file(path.to_str().unwrap(), videoio::CAP_ANY).unwrap();
    assert!(reader.is_opened().unwrap());
    let mut read = 0;
    let mut image = Mat::default();
    while reader.read(&mut image).unwrap() && !image.empty() {
        assert_eq!((image.cols(), image.rows()), (512, 512));
        // Each usable keypoint is a green dot: green well above red at its pixel (the
        // frame has a red blob there before drawing).
        let mut green = 0;
        let usable: Vec<_> = found[read]
            .keypoints()
            .iter()
            .filter(|k| k.is_usable())
            .copied()
            .collect();
        assert_eq!(usable.len(), 14);
        for k in &usable {
            let px = image
                .at_2d::<Vec3b>(k.v_px.round() as i32, k.u_px.round() as i32)
                .unwrap();
            if px[1] as i32 > px[2] as i32 + 60 {
                green += 1;
            }
        }
        assert!(green >= 13, "frame {read}: {green} of 14 keypoints drawn");
        // Away from every keypoint the frame is as it was (MJPG's loss aside).
        let corner = image.at_2d::<Vec3b>(500, 500).unwrap();
        assert!(
            corner[2] < 40 && (20..=60).contains(&corner[1]),
            "{corner:?}"
        );
        read += 1;
    }
    assert_eq!(read, 5);
}
