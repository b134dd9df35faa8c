//! The demo's child processes: started with their logs, stopped with a grace period, killed
//! with the demo.
use super::*;

/// A started child process, stopped (SIGTERM, then SIGKILL) when dropped.
pub struct ManagedChild {
    name: String,
    child: Option<Child>,
    log_file: PathBuf,
}

impl ManagedChild {
    /// Starts `command` (stdout and stderr go to `log_file`).
    pub fn spawn(name: &str, mut command: Command, log_file: &Path) -> Result<Self, DemoError> {
        let io = |source| DemoError::Process {
            what: format!("starting {name}"),
            source,
        };
        let out = std::fs::File::create(log_file).map_err(io)?;
        let err = out.try_clone().map_err(io)?;
        // If the launcher dies without cleaning up (SIGKILL), the child gets SIGTERM.
        // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
        unsafe {
            std::os::unix::process::CommandExt::pre_exec(&mut command, || {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                Ok(())
            });
        }
        let child = command
            .stdin(Stdio::null())
            .stdout(Stdio::from(out))
            .stderr(Stdio::from(err))
            .spawn()
            .map_err(io)?;
        Ok(Self {
            name: name.to_string(),
            child: Some(child),
            log_file: log_file.to_path_buf(),
        })
    }

    /// The process id.
    pub fn id(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    /// The error for this process having exited with `status`: its last line of output
    /// (what it said went wrong) and its log file.
    pub fn failure(&self, what: &str, status: std::process::ExitStatus) -> DemoError {
        let last = std::fs::read_to_string(&self.log_file)
            .ok()
            .and_then(|t| {
                t.lines()
                    .rev()
                    .find(|l| !l.trim().is_empty())
                    .map(str::to_string)
            })
            .unwrap_or_default();
        let detail = if last.is_empty() {
            format!(" (log: {})", self.log_file.display())
        } else {
            format!(": {} (log: {})", last.trim(), self.log_file.display())
        };
        DemoError::ChildFailed {
            what: what.to_string(),
            status,
            detail,
        }
    }

    /// `Some(status)` when the process has exited.
    pub fn exited(&mut self) -> Option<std::process::ExitStatus> {
        self.child
            .as_mut()
            .and_then(|c| c.try_wait().ok().flatten())
    }

    /// Kills the process at once (SIGKILL, fault injection) and reaps it.
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// SIGTERM, wait up to `grace`, then SIGKILL; returns the exit status.
    pub fn stop(&mut self, grace: Duration) -> Option<std::process::ExitStatus> {
        let mut c = self.child.take()?;
        if let Ok(Some(status)) = c.try_wait() {
            return Some(status);
        }
        // SAFETY: sending a signal to our own child by its pid.
        unsafe {
            libc::kill(c.id() as libc::pid_t, libc::SIGTERM);
        }
        let t0 = Instant::now();
        while t0.elapsed() < grace {
            if let Ok(Some(status)) = c.try_wait() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        eprintln!("{}: did not stop within {grace:?}, killing it", self.name);
        let _ = c.kill();
        c.wait().ok()
    }
}

impl Drop for ManagedChild {
    fn drop(&mut self) {
        self.stop(Duration::from_secs(3));
    }
}
