//! The demo from pixels: the rendered camera, perception on its frames, the desired view
//! detected on a rendered image, Figure 10.
use super::*;

/// The perception process: its name and its command (`crossvs-sim keypoints`, or with
/// [`DemoOptions::visual`] `crossvs-perception run` on the rendered frames).
pub(super) fn perception_command(o: &DemoOptions, scenario_path: &Path) -> (&'static str, Command) {
    if let Some(v) = &o.visual {
        return (
            "crossvs-perception run",
            visual_perception_command(v, &o.prefix, &o.out),
        );
    }
    let mut c = Command::new(&o.sim_bin);
    c.arg("keypoints")
        .arg("--scenario")
        .arg(scenario_path)
        .arg("--prefix")
        .arg(&o.prefix)
        .arg("--node-name")
        .arg(format!("crossvs-sim-keypoints-{}", std::process::id()))
        .args(&o.perception_args);
    ("crossvs-sim keypoints", c)
}

/// `crossvs-perception run` on the frames of `<prefix>/frames`, publishing on
/// `<prefix>/keypoints`, and recording in `out` what the drone saw: the frames and
/// keypoints in Foxglove's schemas beside the flight log, and a video with the keypoints
/// drawn (a restarted perception takes the next free names).
pub(crate) fn visual_perception_command(v: &VisualOptions, prefix: &str, out: &Path) -> Command {
    let mut c = Command::new(&v.perception_bin);
    c.arg("run")
        .arg("--model")
        .arg(&v.model)
        .arg("--source")
        .arg(format!("iceoryx2:{prefix}/frames"))
        .arg("--service")
        .arg(format!("{prefix}/keypoints"))
        .arg("--no-spin")
        .arg("--log-frames")
        .arg(free_path(&out.join("frames.mcap")))
        .arg("--video-out")
        .arg(free_path(&out.join("visual.avi")));
    c
}

/// `path`, or the first free `NAME-2.EXT`, `NAME-3.EXT`, ... (`path` itself when none is
/// left: the process that writes it then refuses it and says so).
pub(super) fn free_path(path: &Path) -> PathBuf {
    crossvs_log::file::free_name(path).unwrap_or_else(|_| path.to_path_buf())
}

/// `crossvs-sim frames`: the scenario's target car rendered from the true pose.
pub(super) fn frames_command(o: &DemoOptions, scenario_path: &Path) -> Command {
    let mut c = Command::new(&o.sim_bin);
    c.arg("frames")
        .arg("--scenario")
        .arg(scenario_path)
        .arg("--prefix")
        .arg(&o.prefix)
        .arg("--node-name")
        .arg(format!("crossvs-sim-frames-{}", std::process::id()));
    c
}

pub(super) fn render_error(what: &str) -> impl Fn(crossvs_render::RenderError) -> DemoError + '_ {
    move |e| DemoError::Render {
        what: what.to_string(),
        detail: e.to_string(),
    }
}

/// The look of the rendered frames without the clutter around the target (the desired
/// view is of the source car).
pub(super) fn frame_options(scenario: &Scenario) -> FrameOptions {
    FrameOptions {
        seed: scenario.seed,
        ..FrameOptions::default()
    }
}

/// Renders the source car from the scenario's desired view with the frames' look.
pub(super) fn render_desired_view(scenario: &Scenario) -> Result<RgbImage, DemoError> {
    let what = "the desired view";
    let options = FrameOptions {
        clutter: false,
        ..frame_options(scenario)
    };
    let look = frame_look(scenario, &options).map_err(render_error(what))?;
    let mut renderer = Renderer::new(scenario.camera.intrinsics, options.supersampling)
        .map_err(render_error(what))?;
    let scene = Scene {
        car: &scenario.source,
        world_from_camera: scenario.source_from_desired_camera,
        look: &look,
    };
    Ok(renderer.render(&scene).map_err(render_error(what))?.image)
}

/// The desired view of a visual run: `desired.png` rendered, `desired.json` detected on it
/// by `crossvs-perception desired` (log `desired.log`).
pub(crate) fn desired_keypoints(
    v: &VisualOptions,
    scenario: &Scenario,
    out: &Path,
) -> Result<PathBuf, DemoError> {
    let png = out.join("desired.png");
    let json = out.join("desired.json");
    render_desired_view(scenario)?
        .write_png(&png)
        .map_err(|e| DemoError::Render {
            what: "the desired view".into(),
            detail: e.to_string(),
        })?;
    let mut c = Command::new(&v.perception_bin);
    c.arg("desired")
        .arg("--model")
        .arg(&v.model)
        .arg("--image")
        .arg(&png)
        .arg("--out")
        .arg(&json);
    let mut child = ManagedChild::spawn("crossvs-perception desired", c, &out.join("desired.log"))?;
    loop {
        if let Some(status) = child.exited() {
            if !status.success() {
                return Err(child.failure("crossvs-perception desired", status));
            }
            return Ok(json);
        }
        if signals::stop_requested() {
            return Err(DemoError::Interrupted);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A cross of `half` pixels with a dark outline.
pub(super) fn mark(img: &mut RgbImage, x: f64, y: f64, colour: [u8; 3]) {
    let (x, y) = (x.round() as i64, y.round() as i64);
    for d in -5i64..=5 {
        for w in -1i64..=1 {
            img.put(x + d, y + w, colour);
            img.put(x + w, y + d, colour);
        }
    }
}

/// The paper's Figure 10: the desired view of the source (its detected keypoints in
/// yellow), the start view and the final view of the target (true keypoints green where
/// visible; the desired keypoints in yellow on the final view), side by side.
pub(crate) fn write_figure10(
    scenario: &Scenario,
    desired_json: &Path,
    final_world_from_body: Option<Pose>,
    out: &Path,
) -> Result<PathBuf, DemoError> {
    let what = "figure10.png";
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| DemoError::Io { path, source }
    };
    let text = std::fs::read_to_string(desired_json).map_err(io(desired_json))?;
    let wanted: DesiredKeypoints = serde_json::from_str(&text).map_err(|e| DemoError::Render {
        what: what.into(),
        detail: format!("{}: {e}", desired_json.display()),
    })?;
    let yellow = [255, 220, 0];
    let mut left = render_desired_view(scenario)?;
    for k in wanted.keypoints.iter().filter(|k| k.detected) {
        mark(&mut left, k.u_px, k.v_px, yellow);
    }
    let mut scene =
        FrameScene::new(scenario, frame_options(scenario)).map_err(|e| DemoError::Render {
            what: what.into(),
            detail: e.to_string(),
        })?;
    let initial = scenario.vehicle.state(0);
    let start_pose = body_pose(&initial.position_m, &initial.orientation_wxyz);
    let final_pose = final_world_from_body.unwrap_or(start_pose);
    let mut views = vec![left];
    for (i, pose) in [start_pose, final_pose].iter().enumerate() {
        let r = scene.render(pose, 0).map_err(render_error(what))?;
        let mut img = r.image;
        for k in &r.keypoints {
            if let (Some(p), Visibility::Visible) = (k.pixel, k.visibility) {
                mark(&mut img, p.x, p.y, [0, 230, 0]);
            }
        }
        if i == 1 {
            for k in wanted.keypoints.iter().filter(|k| k.detected) {
                mark(&mut img, k.u_px, k.v_px, yellow);
            }
        }
        views.push(img);
    }
    let gap = 8u32;
    let (w, h) = (views[0].width, views[0].height);
    let width = 3 * w + 2 * gap;
    let mut fig = RgbImage {
        width,
        height: h,
        data: vec![255; (width * h * 3) as usize],
    };
    for (i, v) in views.iter().enumerate() {
        let x0 = i as u32 * (w + gap);
        for y in 0..h.min(v.height) {
            let src = (y * v.width * 3) as usize;
            let dst = ((y * width + x0) * 3) as usize;
            let n = (w.min(v.width) * 3) as usize;
            fig.data[dst..dst + n].copy_from_slice(&v.data[src..src + n]);
        }
    }
    let path = out.join("figure10.png");
    fig.write_png(&path).map_err(|e| DemoError::Render {
        what: what.into(),
        detail: e.to_string(),
    })?;
    Ok(path)
}
