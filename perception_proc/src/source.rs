//! Frame sources through OpenCV: an image file, a folder of images, a video file, a camera,
//! or an RTP/H.264 stream described by an SDP file (the Bebop 2 streams to UDP port 55004),
//! or [`shm_schemas::CameraFrame`]s over iceoryx2 (`iceoryx2:crossvs/frames`, the
//! simulator's rendered camera; see [`crate::shm_source`]).
//!
//! Every [`Frame`] carries its capture time on CLOCK_MONOTONIC, taken when OpenCV handed
//! the decoded frame over (the earliest instant this process can observe; the camera's
//! exposure is earlier by the sensor and transport latency, which OpenCV does not report).
//!
//! Files (image, folder, video) are read on demand, every frame in order: replaying a file
//! is deterministic. Live sources (camera, SDP stream) are read by a grabber thread into a
//! one-frame mailbox, latest wins: when processing falls behind, the older frame is
//! overwritten and counted in [`FrameSource::dropped`], so the process never works on a
//! queue of stale frames (and FFmpeg's socket buffer never fills).

use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;

use opencv::core::Mat;
use opencv::prelude::*;
use opencv::{imgcodecs, videoio};

use crate::frame::{Frame, SourceError, IMAGE_EXTENSIONS};
use crossvs_clock::monotonic_ns;

/// FFmpeg demuxer options OpenCV passes when opening an SDP file: RTP over UDP needs the
/// protocols whitelisted, and low-delay flags keep FFmpeg from buffering frames.
pub const SDP_FFMPEG_OPTIONS: &str =
    "protocol_whitelist;file,rtp,udp|fflags;nobuffer|flags;low_delay|max_delay;0";

/// The environment variable OpenCV's FFmpeg backend reads its capture options from.
pub const FFMPEG_OPTIONS_ENV: &str = "OPENCV_FFMPEG_CAPTURE_OPTIONS";

/// Where frames come from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SourceSpec {
    /// One still image.
    Image(PathBuf),
    /// Every image in a folder (by [`IMAGE_EXTENSIONS`]), in file-name order.
    Folder(PathBuf),
    /// A video file (any container and codec OpenCV's FFmpeg backend reads).
    Video(PathBuf),
    /// A V4L2 camera by index (`/dev/videoN`).
    Camera(i32),
    /// An RTP stream described by an SDP file (e.g. the Bebop 2's H.264 on port 55004).
    Sdp(PathBuf),
    /// A video file replayed as if it were a camera: paced at the file's frame rate by the
    /// grabber thread, latest wins (command line: `live:PATH`). For testing the live path
    /// and for replaying recorded flights in real time.
    LiveVideo(PathBuf),
    /// [`shm_schemas::CameraFrame`]s on an iceoryx2 service (command line:
    /// `iceoryx2:SERVICE`, e.g. `iceoryx2:crossvs/frames`). Live: a reader that falls
    /// behind gets the newest frame.
    Iceoryx2(String),
}

impl SourceSpec {
    /// Interprets a command-line source: `iceoryx2:SERVICE` an iceoryx2 frame service,
    /// `camera:N` or a bare integer is a camera,
    /// `live:PATH` a video replayed in real time, a path ending in `.sdp` an RTP stream, a
    /// folder a folder of images, a path with an image extension an image, and any other
    /// existing file a video. Paths must exist.
    pub fn parse(s: &str) -> Result<Self, SourceError> {
        if let Some(name) = s.strip_prefix("iceoryx2:") {
            if name.is_empty() {
                return Err(SourceError::Iceoryx2 {
                    service: String::new(),
                    reason: format!(
                        "`iceoryx2:` needs a service name, e.g. `iceoryx2:{}`",
                        shm_schemas::FRAMES_SERVICE
                    ),
                });
            }
            return Ok(Self::Iceoryx2(name.to_string()));
        }
        if let Some(p) = s.strip_prefix("live:") {
            let path = PathBuf::from(p);
            if !path.is_file() {
                return Err(SourceError::NotFound { path });
            }
            return Ok(Self::LiveVideo(path));
        }
        let index = s.strip_prefix("camera:").unwrap_or(s);
        if let Ok(i) = index.parse::<i32>() {
            if i >= 0 {
                return Ok(Self::Camera(i));
            }
        }
        let path = PathBuf::from(s);
        if !path.exists() {
            return Err(SourceError::NotFound { path });
        }
        if path.is_dir() {
            return Ok(Self::Folder(path));
        }
        let ext = extension_lower(&path);
        Ok(match ext.as_deref() {
            Some("sdp") => Self::Sdp(path),
            Some(e) if IMAGE_EXTENSIONS.contains(&e) => Self::Image(path),
            _ => Self::Video(path),
        })
    }

    /// True for sources that produce frames in real time (camera, stream).
    pub fn is_live(&self) -> bool {
        matches!(
            self,
            Self::Camera(_) | Self::Sdp(_) | Self::LiveVideo(_) | Self::Iceoryx2(_)
        )
    }
}

/// A running frame source.
pub struct FrameSource {
    what: String,
    kind: Kind,
    next_index: u64,
}

enum Kind {
    Images {
        paths: Vec<PathBuf>,
        next: usize,
    },
    Video {
        capture: videoio::VideoCapture,
    },
    Live(LiveGrabber),
    Shm {
        subscriber: crate::shm_source::FrameSubscriber,
        first_timeout: std::time::Duration,
    },
}

impl std::fmt::Debug for FrameSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrameSource")
            .field("what", &self.what)
            .finish_non_exhaustive()
    }
}

impl FrameSource {
    /// Opens a source. For [`SourceSpec::Sdp`], sets [`FFMPEG_OPTIONS_ENV`] to
    /// [`SDP_FFMPEG_OPTIONS`] unless it is already set (call this before starting other
    /// threads that read the environment).
    pub fn open(spec: &SourceSpec) -> Result<Self, SourceError> {
        Self::open_with_timeout(spec, LIVE_OPEN_TIMEOUT)
    }

    /// [`FrameSource::open`] with the time a live source may take to open (and, for a
    /// stream, to receive enough packets to know its format) instead of
    /// [`LIVE_OPEN_TIMEOUT`].
    pub fn open_with_timeout(
        spec: &SourceSpec,
        open_timeout: std::time::Duration,
    ) -> Result<Self, SourceError> {
        let (what, kind) = match spec {
            SourceSpec::Image(path) => {
                if !path.is_file() {
                    return Err(SourceError::NotFound { path: path.clone() });
                }
                (
                    format!("image {path:?}"),
                    Kind::Images {
                        paths: vec![path.clone()],
                        next: 0,
                    },
                )
            }
            SourceSpec::Folder(path) => {
                let paths = list_images(path)?;
                (format!("folder {path:?}"), Kind::Images { paths, next: 0 })
            }
            SourceSpec::Video(path) => {
                let what = format!("video {path:?}");
                if !path.is_file() {
                    return Err(SourceError::NotFound { path: path.clone() });
                }
                let capture = open_file_capture(path, &what)?;
                (what, Kind::Video { capture })
            }
            SourceSpec::Camera(index) => {
                let what = format!("camera {index}");
                let index = *index;
                let grabber = LiveGrabber::start(what.clone(), false, open_timeout, move || {
                    videoio::VideoCapture::new(index, videoio::CAP_ANY)
                })?;
                (what, Kind::Live(grabber))
            }
            SourceSpec::Sdp(path) => {
                let what = format!("SDP stream {path:?}");
                if !path.is_file() {
                    return Err(SourceError::NotFound { path: path.clone() });
                }
                if std::env::var_os(FFMPEG_OPTIONS_ENV).is_none() {
                    std::env::set_var(FFMPEG_OPTIONS_ENV, SDP_FFMPEG_OPTIONS);
                }
                let path_str = path.to_string_lossy().into_owned();
                let grabber = LiveGrabber::start(what.clone(), false, open_timeout, move || {
                    videoio::VideoCapture::from_file(&path_str, videoio::CAP_FFMPEG)
                })?;
                (what, Kind::Live(grabber))
            }
            SourceSpec::LiveVideo(path) => {
                let what = format!("live replay of {path:?}");
                if !path.is_file() {
                    return Err(SourceError::NotFound { path: path.clone() });
                }
                let path = path.clone();
                let grabber = LiveGrabber::start(what.clone(), true, open_timeout, move || {
                    videoio::VideoCapture::from_file(&path, videoio::CAP_FFMPEG)
                })?;
                (what, Kind::Live(grabber))
            }
            SourceSpec::Iceoryx2(name) => (
                format!("iceoryx2 service `{name}`"),
                Kind::Shm {
                    subscriber: crate::shm_source::FrameSubscriber::open(name)?,
                    first_timeout: open_timeout,
                },
            ),
        };
        Ok(Self {
            what,
            kind,
            next_index: 0,
        })
    }

    /// The source, in words (for logs and errors).
    pub fn description(&self) -> &str {
        &self.what
    }

    /// True for a camera or stream (frames may be dropped, latest wins).
    pub fn is_live(&self) -> bool {
        matches!(self.kind, Kind::Live(_) | Kind::Shm { .. })
    }

    /// Frames a live source captured but overwrote before they were taken (0 for files).
    pub fn dropped(&self) -> u64 {
        match &self.kind {
            Kind::Live(g) => g.dropped(),
            Kind::Shm { subscriber, .. } => subscriber.dropped(),
            _ => 0,
        }
    }

    /// The next frame, `Ok(None)` at the end of a file or stream. For live sources this
    /// blocks until a frame newer than the last one returned is available.
    pub fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        let frame = match &mut self.kind {
            Kind::Images { paths, next } => {
                let Some(path) = paths.get(*next) else {
                    return Ok(None);
                };
                *next += 1;
                let image = imgcodecs::imread(path, imgcodecs::IMREAD_COLOR)?;
                let capture_time_ns = monotonic_ns();
                if image.empty() {
                    return Err(SourceError::UnreadableImage { path: path.clone() });
                }
                Some(Frame {
                    image,
                    capture_time_ns,
                    index: self.next_index,
                    stream_time_ms: None,
                    camera_id: None,
                })
            }
            Kind::Video { capture } => {
                let mut image = Mat::default();
                if !capture.read(&mut image)? || image.empty() {
                    return Ok(None);
                }
                let capture_time_ns = monotonic_ns();
                let stream_time_ms = capture.get(videoio::CAP_PROP_POS_MSEC).ok();
                Some(Frame {
                    image: to_bgr(image, &self.what)?,
                    capture_time_ns,
                    index: self.next_index,
                    stream_time_ms,
                    camera_id: None,
                })
            }
            Kind::Live(grabber) => grabber.take()?,
            Kind::Shm {
                subscriber,
                first_timeout,
            } => subscriber.next_frame(*first_timeout)?,
        };
        if let Some(f) = &frame {
            self.next_index = f.index + 1;
        }
        Ok(frame)
    }
}

fn extension_lower(path: &Path) -> Option<String> {
    path.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
}

fn list_images(folder: &Path) -> Result<Vec<PathBuf>, SourceError> {
    let io = |source| SourceError::Io {
        path: folder.to_path_buf(),
        source,
    };
    let mut paths = Vec::new();
    for entry in std::fs::read_dir(folder).map_err(io)? {
        let path = entry.map_err(io)?.path();
        if path.is_file()
            && extension_lower(&path).is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.as_str()))
        {
            paths.push(path);
        }
    }
    if paths.is_empty() {
        return Err(SourceError::EmptyFolder {
            path: folder.to_path_buf(),
        });
    }
    paths.sort();
    Ok(paths)
}

fn open_file_capture(path: &Path, what: &str) -> Result<videoio::VideoCapture, SourceError> {
    let capture = videoio::VideoCapture::from_file(path, videoio::CAP_FFMPEG)?;
    if !capture.is_opened()? {
        return Err(SourceError::OpenFailed {
            what: what.to_string(),
        });
    }
    Ok(capture)
}

/// Makes sure a frame is 8-bit 3-channel BGR and continuous.
fn to_bgr(image: Mat, what: &str) -> Result<Mat, SourceError> {
    use opencv::core::CV_8U;
    let (channels, depth) = (image.channels(), image.depth());
    if depth != CV_8U {
        return Err(SourceError::UnsupportedFrame {
            what: what.to_string(),
            channels,
            depth,
        });
    }
    let image = match channels {
        3 => image,
        1 => {
            let mut out = Mat::default();
            opencv::imgproc::cvt_color_def(&image, &mut out, opencv::imgproc::COLOR_GRAY2BGR)?;
            out
        }
        4 => {
            let mut out = Mat::default();
            opencv::imgproc::cvt_color_def(&image, &mut out, opencv::imgproc::COLOR_BGRA2BGR)?;
            out
        }
        _ => {
            return Err(SourceError::UnsupportedFrame {
                what: what.to_string(),
                channels,
                depth,
            })
        }
    };
    if image.is_continuous() {
        Ok(image)
    } else {
        Ok(image.try_clone()?)
    }
}

/// The one-frame mailbox between a live grabber thread and the consumer.
struct Mailbox {
    frame: Option<Frame>,
    dropped: u64,
    finished: bool,
    error: Option<SourceError>,
    stop: bool,
}

struct LiveGrabber {
    shared: Arc<(Mutex<Mailbox>, Condvar)>,
    thread: Option<JoinHandle<()>>,
    what: String,
}

impl LiveGrabber {
    /// Opens the capture on a new thread (so a blocking open of a stream does not need to
    /// be `Send`) and waits for it to report whether the open worked.
    fn start<F>(
        what: String,
        paced: bool,
        open_timeout: std::time::Duration,
        open: F,
    ) -> Result<Self, SourceError>
    where
        F: FnOnce() -> opencv::Result<videoio::VideoCapture> + Send + 'static,
    {
        let shared = Arc::new((
            Mutex::new(Mailbox {
                frame: None,
                dropped: 0,
                finished: false,
                error: None,
                stop: false,
            }),
            Condvar::new(),
        ));
        let (opened_tx, opened_rx) = std::sync::mpsc::channel::<Result<(), SourceError>>();
        let thread_shared = Arc::clone(&shared);
        let thread_what = what.clone();
        let thread = std::thread::Builder::new()
            .name("frame-grabber".into())
            .spawn(move || {
                let capture = match open() {
                    Ok(c) if c.is_opened().unwrap_or(false) => c,
                    Ok(_) => {
                        let _ = opened_tx.send(Err(SourceError::OpenFailed { what: thread_what }));
                        return;
                    }
                    Err(e) => {
                        let _ = opened_tx.send(Err(SourceError::OpenCv(e)));
                        return;
                    }
                };
                let _ = opened_tx.send(Ok(()));
                grab_loop(capture, &thread_shared, &thread_what, paced);
            })
            .map_err(|_| SourceError::GrabberDied { what: what.clone() })?;
        match opened_rx.recv_timeout(open_timeout) {
            Ok(Ok(())) => Ok(Self {
                shared,
                thread: Some(thread),
                what,
            }),
            Ok(Err(e)) => {
                let _ = thread.join();
                Err(e)
            }
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                // The thread is still blocked in OpenCV's open: leave it, tell it to stop.
                if let Ok(mut m) = shared.0.lock() {
                    m.stop = true;
                }
                Err(SourceError::OpenTimeout {
                    what,
                    seconds: open_timeout.as_secs_f64(),
                })
            }
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                let _ = thread.join();
                Err(SourceError::GrabberDied { what })
            }
        }
    }

    fn dropped(&self) -> u64 {
        self.shared.0.lock().map(|m| m.dropped).unwrap_or(0)
    }

    fn take(&mut self) -> Result<Option<Frame>, SourceError> {
        let (lock, cvar) = &*self.shared;
        let mut mailbox = lock.lock().map_err(|_| SourceError::GrabberDied {
            what: self.what.clone(),
        })?;
        loop {
            if let Some(frame) = mailbox.frame.take() {
                return Ok(Some(frame));
            }
            if let Some(e) = mailbox.error.take() {
                return Err(e);
            }
            if mailbox.finished {
                return Ok(None);
            }
            mailbox = cvar.wait(mailbox).map_err(|_| SourceError::GrabberDied {
                what: self.what.clone(),
            })?;
        }
    }
}

/// How long a live source may take to open and deliver its stream's parameters.
pub const LIVE_OPEN_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(15);

fn grab_loop(
    mut capture: videoio::VideoCapture,
    shared: &(Mutex<Mailbox>, Condvar),
    what: &str,
    paced: bool,
) {
    let (lock, cvar) = shared;
    let mut index = 0u64;
    let period_ns = if paced {
        capture
            .get(videoio::CAP_PROP_FPS)
            .ok()
            .filter(|f| *f > 0.0 && f.is_finite())
            .map(|f| (1e9 / f) as u64)
    } else {
        None
    };
    let start_ns = monotonic_ns();
    loop {
        if lock.lock().map(|m| m.stop).unwrap_or(true) {
            break;
        }
        if let Some(p) = period_ns {
            // Frame `index` is due at start + index * period (no drift from read times).
            let due = start_ns + index * p;
            let now = monotonic_ns();
            if due > now {
                std::thread::sleep(std::time::Duration::from_nanos(due - now));
            }
        }
        let mut image = Mat::default();
        let result = capture.read(&mut image);
        let capture_time_ns = monotonic_ns();
        let outcome = match result {
            Ok(true) if !image.empty() => to_bgr(image, what).map(Some),
            Ok(_) => Ok(None),
            Err(e) => Err(SourceError::OpenCv(e)),
        };
        let Ok(mut mailbox) = lock.lock() else { break };
        match outcome {
            Ok(Some(image)) => {
                if mailbox.frame.is_some() {
                    mailbox.dropped += 1;
                }
                mailbox.frame = Some(Frame {
                    image,
                    capture_time_ns,
                    index,
                    stream_time_ms: None,
                    camera_id: None,
                });
                index += 1;
            }
            Ok(None) => {
                mailbox.finished = true;
                cvar.notify_all();
                break;
            }
            Err(e) => {
                mailbox.error = Some(e);
                mailbox.finished = true;
                cvar.notify_all();
                break;
            }
        }
        cvar.notify_all();
    }
}

impl Drop for LiveGrabber {
    fn drop(&mut self) {
        if let Ok(mut m) = self.shared.0.lock() {
            m.stop = true;
        }
        // A capture blocked in read() on a silent stream may never return: do not wait
        // for it. The thread ends at its next frame; the process may exit before.
        drop(self.thread.take());
    }
}
