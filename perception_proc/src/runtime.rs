//! Finding and loading the ONNX Runtime shared library (ort's `load-dynamic`).
//!
//! ort would panic at its first use if the library cannot be loaded, so this module checks
//! the file, `dlopen`s it and reads its version itself, and only then hands it to ort. Every
//! failure is a [`RuntimeError`] that says what to do.
//!
//! Search order (first hit wins):
//! 1. an explicit path (`--ort-lib`),
//! 2. the `ORT_DYLIB_PATH` environment variable,
//! 3. `.cache/onnxruntime/libonnxruntime.so*` in the working directory or any parent,
//! 4. the same under every parent of the running executable (so binaries in `target/`
//!    find the project's copy),
//! 5. the ONNX Runtime wheel inside the project's venv (`.venv`, made by
//!    scripts/setup.sh) or the test venv (`target/perception-venv`):
//!    `lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so*`, under the same parents.

use std::ffi::{CStr, CString};
use std::path::{Path, PathBuf};

/// The oldest ONNX Runtime minor version (1.x) this build works with: ort's `api-31`.
pub const MIN_ORT_MINOR: u32 = ort::MINOR_VERSION;

/// What to do when the library is missing or too old (part of every error message).
pub const INSTALL_HINT: &str =
    "install it with `pip install 'onnxruntime>=1.31'` and point ORT_DYLIB_PATH at \
     <site-packages>/onnxruntime/capi/libonnxruntime.so.<version> (or copy that file into \
     .cache/onnxruntime/ in the project)";

/// Why the runtime could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    /// No candidate library was found.
    #[error("ONNX Runtime shared library not found (looked at: {looked_at}); {INSTALL_HINT}")]
    NotFound {
        /// Where the search looked, in words.
        looked_at: String,
    },
    /// The configured path does not name a file.
    #[error("ONNX Runtime library {path:?} (from {origin}) does not exist or is not a file; {INSTALL_HINT}")]
    Missing {
        /// The path.
        path: PathBuf,
        /// Where the path came from.
        origin: &'static str,
    },
    /// `dlopen` failed (not a shared library, wrong architecture, missing dependency).
    #[error("could not load ONNX Runtime library {path:?}: {reason}; {INSTALL_HINT}")]
    Dlopen {
        /// The path.
        path: PathBuf,
        /// `dlerror()`'s text.
        reason: String,
    },
    /// The library does not export ONNX Runtime's entry point.
    #[error("{path:?} loads but is not ONNX Runtime (no OrtGetApiBase symbol); {INSTALL_HINT}")]
    NotOnnxRuntime {
        /// The path.
        path: PathBuf,
    },
    /// The library is older than this build needs.
    #[error("ONNX Runtime at {path:?} is version {version}, this build needs 1.{MIN_ORT_MINOR} or newer; {INSTALL_HINT}")]
    TooOld {
        /// The path.
        path: PathBuf,
        /// The version it reports.
        version: String,
    },
    /// ort refused the library or could not create its environment.
    #[error("ONNX Runtime at {path:?} failed to initialise: {reason}")]
    Init {
        /// The path.
        path: PathBuf,
        /// ort's message.
        reason: String,
    },
    /// The process already loaded another ONNX Runtime library (one per process).
    #[error("ONNX Runtime is already loaded from {loaded:?} in this process; cannot switch to {requested:?}")]
    AlreadyLoaded {
        /// The library loaded first.
        loaded: PathBuf,
        /// The one asked for now.
        requested: PathBuf,
    },
}

/// A loaded ONNX Runtime: the library plus ort's environment. Sessions are created from it,
/// which is what guarantees ort is never used before the library is known to load.
#[derive(Clone)]
pub struct Runtime {
    environment: ort::environment::Environment,
    path: PathBuf,
    version: String,
}

impl std::fmt::Debug for Runtime {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Runtime")
            .field("path", &self.path)
            .field("version", &self.version)
            .finish_non_exhaustive()
    }
}

static LOADED: std::sync::OnceLock<Runtime> = std::sync::OnceLock::new();
static LOAD_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

impl Runtime {
    /// Finds the library (see the module docs for the order) and loads it.
    pub fn load(explicit: Option<&Path>) -> Result<Self, RuntimeError> {
        let (path, origin) = locate(explicit)?;
        Self::load_from(&path, origin)
    }

    /// Loads the library at `path`; `origin` says where the path came from (for errors).
    /// ONNX Runtime can be loaded once per process: asking again for the same file returns
    /// the loaded runtime, another file is an error.
    pub fn load_from(path: &Path, origin: &'static str) -> Result<Self, RuntimeError> {
        let _guard = LOAD_LOCK.lock().unwrap_or_else(|p| p.into_inner());
        if !path.is_file() {
            return Err(RuntimeError::Missing {
                path: path.to_path_buf(),
                origin,
            });
        }
        let path = path.canonicalize().unwrap_or_else(|_| path.to_path_buf());
        if let Some(rt) = LOADED.get() {
            return if rt.path == path {
                Ok(rt.clone())
            } else {
                Err(RuntimeError::AlreadyLoaded {
                    loaded: rt.path.clone(),
                    requested: path,
                })
            };
        }
        let version = probe_version(&path)?;
        let minor = version
            .split('.')
            .nth(1)
            .and_then(|m| m.parse::<u32>().ok())
            .unwrap_or(0);
        let major = version
            .split('.')
            .next()
            .and_then(|m| m.parse::<u32>().ok())
            .unwrap_or(0);
        if major < 1 || (major == 1 && minor < MIN_ORT_MINOR) {
            return Err(RuntimeError::TooOld { path, version });
        }
        let init_err = |reason: String| RuntimeError::Init {
            path: path.clone(),
            reason,
        };
        let environment = ort::init_from(&path)
            .map_err(|e| init_err(e.to_string()))?
            .with_name("crossvs-perception")
            .with_telemetry(false)
            .build()
            .map_err(|e| init_err(e.to_string()))?;
        let rt = Self {
            environment,
            path,
            version,
        };
        let _ = LOADED.set(rt.clone());
        Ok(rt)
    }

    /// The library file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The version the library reports, e.g. `1.32.0`.
    pub fn version(&self) -> &str {
        &self.version
    }

    /// ort's environment, for creating sessions.
    pub fn environment(&self) -> &ort::environment::Environment {
        &self.environment
    }
}

/// Finds the library without loading it; returns the path and where it came from.
pub fn locate(explicit: Option<&Path>) -> Result<(PathBuf, &'static str), RuntimeError> {
    if let Some(p) = explicit {
        return Ok((p.to_path_buf(), "--ort-lib"));
    }
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        return Ok((PathBuf::from(p), "ORT_DYLIB_PATH"));
    }
    let mut roots: Vec<PathBuf> = Vec::new();
    if let Ok(cwd) = std::env::current_dir() {
        roots.extend(cwd.ancestors().map(Path::to_path_buf));
    }
    if let Ok(exe) = std::env::current_exe() {
        if let Some(dir) = exe.parent() {
            roots.extend(dir.ancestors().map(Path::to_path_buf));
        }
    }
    for root in &roots {
        if let Some(p) = newest_lib_in(&root.join(".cache/onnxruntime")) {
            return Ok((p, ".cache/onnxruntime"));
        }
    }
    for root in &roots {
        for venv in [".venv", "target/perception-venv"] {
            if let Some(p) = wheel_lib_in_venv(&root.join(venv)) {
                return Ok((p, "a venv's onnxruntime wheel"));
            }
        }
    }
    Err(RuntimeError::NotFound {
        looked_at: "--ort-lib, ORT_DYLIB_PATH, .cache/onnxruntime/, .venv/ and target/perception-venv/ under the \
                    working directory, the executable's folder and their parents"
            .into(),
    })
}

/// The onnxruntime wheel's library inside a venv (`lib/python3*/site-packages/onnxruntime/capi/`).
fn wheel_lib_in_venv(venv: &Path) -> Option<PathBuf> {
    for e in std::fs::read_dir(venv.join("lib")).ok()?.flatten() {
        let capi = e.path().join("site-packages/onnxruntime/capi");
        if let Some(p) = newest_lib_in(&capi) {
            return Some(p);
        }
    }
    None
}

/// The `libonnxruntime.so*` file with the longest (most specific) name in `dir`.
fn newest_lib_in(dir: &Path) -> Option<PathBuf> {
    let mut best: Option<PathBuf> = None;
    for e in std::fs::read_dir(dir).ok()?.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with("libonnxruntime.so") && e.path().is_file() {
            let better = best
                .as_ref()
                .is_none_or(|b| name.len() > b.file_name().map_or(0, |n| n.len()));
            if better {
                best = Some(e.path());
            }
        }
    }
    best
}

/// `dlopen`s the library and asks it for its version, without involving ort.
fn probe_version(path: &Path) -> Result<String, RuntimeError> {
    use std::os::unix::ffi::OsStrExt;
    let c_path = CString::new(path.as_os_str().as_bytes()).map_err(|_| RuntimeError::Dlopen {
        path: path.to_path_buf(),
        reason: "path contains a NUL byte".into(),
    })?;
    // SAFETY: dlopen with a valid C string; the handle is kept open for the process's life
    // (ort opens the same library again and shares the handle).
    let handle = unsafe { libc::dlopen(c_path.as_ptr(), libc::RTLD_NOW | libc::RTLD_LOCAL) };
    if handle.is_null() {
        return Err(RuntimeError::Dlopen {
            path: path.to_path_buf(),
            reason: dlerror_text(),
        });
    }
    // SAFETY: dlsym on a valid handle with a valid C string.
    let sym = unsafe { libc::dlsym(handle, c"OrtGetApiBase".as_ptr()) };
    if sym.is_null() {
        // SAFETY: the handle came from dlopen and nothing from it is in use.
        unsafe { libc::dlclose(handle) };
        return Err(RuntimeError::NotOnnxRuntime {
            path: path.to_path_buf(),
        });
    }
    type GetApiBase = unsafe extern "C" fn() -> *const ort::sys::OrtApiBase;
    // SAFETY: OrtGetApiBase has this signature in every ONNX Runtime release; its result and
    // the version string are static data owned by the library, which stays loaded.
    let version = unsafe {
        let get: GetApiBase = std::mem::transmute::<*mut libc::c_void, GetApiBase>(sym);
        let base = get();
        if base.is_null() {
            return Err(RuntimeError::NotOnnxRuntime {
                path: path.to_path_buf(),
            });
        }
        let s = ((*base).GetVersionString)();
        if s.is_null() {
            return Err(RuntimeError::NotOnnxRuntime {
                path: path.to_path_buf(),
            });
        }
        CStr::from_ptr(s).to_string_lossy().into_owned()
    };
    Ok(version)
}

fn dlerror_text() -> String {
    // SAFETY: dlerror returns a thread-local C string or null.
    let e = unsafe { libc::dlerror() };
    if e.is_null() {
        "unknown dlopen error".into()
    } else {
        // SAFETY: non-null dlerror result is a valid C string until the next dl* call.
        unsafe { CStr::from_ptr(e) }.to_string_lossy().into_owned()
    }
}
