//! iceoryx2 ports of the servo process: KeypointFrames in, Telemetry and (in simulation)
//! GroundTruthPose out. The keypoint service has its settings in
//! `shm_schemas::keypoints_service` ([`keypoint_subscriber`], [`keypoint_publisher`]); the
//! others use iceoryx2's default QoS, so that any process opening them (monitors, the
//! simulator) agrees.

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use shm_schemas::{
    CommandFrame, GroundTruthPose, KeypointFrame, ShmMessage, Telemetry, VehicleState,
    VelocityCommand,
};

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

use crate::ring::{ring, Producer};
use crossvs_config::servo_config::ServiceNames;

/// Why an iceoryx2 port could not be set up or used.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// A node, service or port could not be created.
    #[error("iceoryx2 {what}: {message}")]
    Setup {
        /// What failed.
        what: String,
        /// iceoryx2's error.
        message: String,
    },
}

fn setup(what: impl Into<String>, e: impl std::fmt::Debug) -> IpcError {
    IpcError::Setup {
        what: what.into(),
        message: format!("{e:?}"),
    }
}

/// Quietens iceoryx2's logger (warnings about the missing config file otherwise).
pub fn quiet_iceoryx2() {
    set_log_level_from_env_or(LogLevel::Error);
}

/// An iceoryx2 node that leaves SIGINT/SIGTERM to the process.
pub fn create_node(name: &str) -> Result<Node<ipc::Service>, IpcError> {
    let node_name = NodeName::new(name).map_err(|e| setup(format!("node name `{name}`"), e))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| setup("node", e))?;
    // A publisher killed earlier leaves its ports behind; free them.
    let _ = node.try_cleanup_dead_nodes();
    Ok(node)
}

fn service_name(name: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(name).map_err(|e| setup(format!("service name `{name}`"), e))
}

/// Opens (or creates) a publish-subscribe service of `T` with the default QoS. `T` is a
/// [`ShmMessage`]: any bytes another process writes are a valid `T`.
pub fn publisher<T: ShmMessage + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<Publisher<ipc::Service, T, ()>, IpcError> {
    let service = node
        .service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .open_or_create()
        .map_err(|e| setup(format!("service `{name}`"), e))?;
    service
        .publisher_builder()
        .create()
        .map_err(|e| setup(format!("publisher on `{name}`"), e))
}

/// Subscribes to the keypoint service `name` (`shm_schemas::keypoints_service`'s
/// settings, whoever creates it).
pub fn keypoint_subscriber(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<Subscriber<ipc::Service, KeypointFrame, ()>, IpcError> {
    shm_schemas::keypoints_service::open_or_create(node, &service_name(name)?)
        .map_err(|e| setup(format!("service `{name}`"), e))?
        .subscriber_builder()
        .create()
        .map_err(|e| setup(format!("subscriber on `{name}`"), e))
}

/// A publisher on the keypoint service `name` (`shm_schemas::keypoints_service`'s
/// settings): what a perception process, or a test standing in for one, sends on.
pub fn keypoint_publisher(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<Publisher<ipc::Service, KeypointFrame, ()>, IpcError> {
    shm_schemas::keypoints_service::open_or_create(node, &service_name(name)?)
        .map_err(|e| setup(format!("service `{name}`"), e))?
        .publisher_builder()
        .create()
        .map_err(|e| setup(format!("publisher on `{name}`"), e))
}

/// Opens (or creates) a publish-subscribe service of `T` and subscribes.
pub fn subscriber<T: ShmMessage + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<Subscriber<ipc::Service, T, ()>, IpcError> {
    let service = node
        .service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .open_or_create()
        .map_err(|e| setup(format!("service `{name}`"), e))?;
    service
        .subscriber_builder()
        .create()
        .map_err(|e| setup(format!("subscriber on `{name}`"), e))
}

/// Sends a copy of `value`; returns false when iceoryx2 refused (counted by the caller).
pub fn send<T: std::fmt::Debug + ZeroCopySend + Copy + 'static>(
    publisher: &Publisher<ipc::Service, T, ()>,
    value: &T,
) -> bool {
    match publisher.loan_uninit() {
        Ok(sample) => sample.write_payload(*value).send().is_ok(),
        Err(_) => false,
    }
}

/// The servo's outgoing ports on their own thread. iceoryx2 0.10 allocates a small shared
/// state on the heap for every loaned sample, so the loop only pushes into preallocated
/// rings and wakes this thread (no allocation, no blocking); the thread sends.
pub struct OutputThread {
    telemetry: Producer<Telemetry>,
    ground_truth: Producer<GroundTruthPose>,
    commands: Option<Producer<VelocityCommand>>,
    stop: Arc<AtomicBool>,
    failures: Arc<AtomicU64>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl OutputThread {
    /// Starts the thread with its own node (`<node_name>-out`), a Telemetry publisher,
    /// with `ground_truth` a GroundTruthPose publisher, with `commands` a VelocityCommand
    /// publisher (for [`IpcLink`], see [`OutputThread::take_command_sender`]); waits until
    /// they exist.
    pub fn start(
        node_name: &str,
        names: &ServiceNames,
        ground_truth: bool,
        commands: bool,
    ) -> Result<Self, IpcError> {
        let (telemetry, mut tel_rx) = ring::<Telemetry>(256);
        let (gt_tx, mut gt_rx) = ring::<GroundTruthPose>(256);
        let (cmd_tx, mut cmd_rx) = ring::<VelocityCommand>(64);
        let stop = Arc::new(AtomicBool::new(false));
        let failures = Arc::new(AtomicU64::new(0));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), IpcError>>();
        let (stop_t, failures_t) = (Arc::clone(&stop), Arc::clone(&failures));
        let (node_name, names) = (format!("{node_name}-out"), names.clone());
        let thread = std::thread::Builder::new()
            .name("crossvs-out".into())
            .spawn(move || {
                let setup = (|| -> Result<_, IpcError> {
                    let node = create_node(&node_name)?;
                    let tel = publisher::<Telemetry>(&node, &names.telemetry)?;
                    let gt = if ground_truth {
                        Some(publisher::<GroundTruthPose>(&node, &names.ground_truth)?)
                    } else {
                        None
                    };
                    let cmd = if commands {
                        Some(publisher::<VelocityCommand>(
                            &node,
                            &names.velocity_command,
                        )?)
                    } else {
                        None
                    };
                    Ok((node, tel, gt, cmd))
                })();
                let (_node, tel, gt, cmd) = match setup {
                    Ok(v) => {
                        let _ = ready_tx.send(Ok(()));
                        v
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                loop {
                    let stopping = stop_t.load(Ordering::Acquire);
                    // Commands first: they are the latency-critical output.
                    while let Some(c) = cmd_rx.pop() {
                        if let Some(p) = &cmd {
                            if !send(p, &c) {
                                failures_t.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                    }
                    while let Some(t) = tel_rx.pop() {
                        if !send(&tel, &t) {
                            failures_t.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    while let Some(g) = gt_rx.pop() {
                        if let Some(p) = &gt {
                            if !send(p, &g) {
                                failures_t.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                    }
                    if stopping {
                        break;
                    }
                    std::thread::park_timeout(std::time::Duration::from_millis(5));
                }
            })
            .map_err(|e| setup("output thread", e))?;
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(e),
            Err(e) => return Err(setup("output thread", e)),
        }
        Ok(Self {
            telemetry,
            ground_truth: gt_tx,
            commands: commands.then_some(cmd_tx),
            stop,
            failures,
            thread: Some(thread),
        })
    }

    fn wake(&self) {
        if let Some(t) = &self.thread {
            t.thread().unpark();
        }
    }

    /// Queues a Telemetry sample; false when the ring is full (counted).
    pub fn telemetry(&mut self, t: &Telemetry) -> bool {
        let ok = self.telemetry.push(t);
        self.wake();
        ok
    }

    /// Queues a ground-truth sample; false when the ring is full (counted).
    pub fn ground_truth(&mut self, g: &GroundTruthPose) -> bool {
        let ok = self.ground_truth.push(g);
        self.wake();
        ok
    }

    /// The sending end for velocity commands (once; when started with `commands`).
    pub fn take_command_sender(&mut self) -> Option<CommandSender> {
        let producer = self.commands.take()?;
        let thread = self.thread.as_ref()?.thread().clone();
        Some(CommandSender { producer, thread })
    }

    /// Samples dropped (full rings) or refused by iceoryx2, so far.
    pub fn failures(&self) -> u64 {
        self.failures.load(Ordering::Relaxed)
            + self.telemetry.dropped()
            + self.ground_truth.dropped()
    }

    /// Sends what is queued and stops the thread.
    pub fn finish(&mut self) {
        self.stop.store(true, Ordering::Release);
        self.wake();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for OutputThread {
    fn drop(&mut self) {
        self.finish();
    }
}

/// The servo process's ports.
pub struct ServoPorts {
    /// Keeps the node alive.
    pub node: Node<ipc::Service>,
    /// KeypointFrames from perception.
    pub keypoints: Subscriber<ipc::Service, KeypointFrame, ()>,
    /// Telemetry and ground truth out, through the output thread.
    pub out: OutputThread,
    /// Samples iceoryx2 refused to receive, since start.
    pub errors: u64,
}

impl ServoPorts {
    /// Opens the servo's services (`commands`: also a VelocityCommand publisher, for
    /// [`IpcLink`]).
    pub fn open(
        node_name: &str,
        names: &ServiceNames,
        ground_truth: bool,
        commands: bool,
    ) -> Result<Self, IpcError> {
        let node = create_node(node_name)?;
        let keypoints = keypoint_subscriber(&node, &names.keypoints)?;
        let out = OutputThread::start(node_name, names, ground_truth, commands)?;
        Ok(Self {
            node,
            keypoints,
            out,
            errors: 0,
        })
    }

    /// Hands every waiting KeypointFrame to `f`, oldest first. Does not allocate.
    pub fn drain_keypoints(&mut self, mut f: impl FnMut(&KeypointFrame)) {
        loop {
            match self.keypoints.receive() {
                Ok(Some(sample)) => f(sample.payload()),
                Ok(None) => break,
                Err(_) => {
                    self.errors += 1;
                    break;
                }
            }
        }
    }
}

/// Queues velocity commands for the [`OutputThread`] (ring push and wake-up: no
/// allocation, no blocking).
pub struct CommandSender {
    producer: Producer<VelocityCommand>,
    thread: std::thread::Thread,
}

impl CommandSender {
    /// Queues a command; false (counted) when the ring is full.
    pub fn send(&mut self, c: &VelocityCommand) -> bool {
        let ok = self.producer.push(c);
        self.thread.unpark();
        ok
    }
}

/// A vehicle in another process over iceoryx2: VehicleState in (latest wins; missing or
/// older than the timeout is an error, so the core holds), VelocityCommand out through the
/// servo's [`OutputThread`]. Does not allocate.
pub struct IpcLink {
    states: Subscriber<ipc::Service, VehicleState, ()>,
    commands: CommandSender,
    latest: Option<VehicleState>,
    timeout_ns: u64,
    frame: CommandFrame,
}

impl IpcLink {
    /// Subscribes to `names.vehicle_state` on `node`; commands go through `commands`;
    /// `frame` is the command frame the vehicle takes.
    pub fn open(
        node: &Node<ipc::Service>,
        names: &ServiceNames,
        commands: CommandSender,
        timeout_ns: u64,
        frame: CommandFrame,
    ) -> Result<Self, IpcError> {
        Ok(Self {
            states: subscriber::<VehicleState>(node, &names.vehicle_state)?,
            commands,
            latest: None,
            timeout_ns,
            frame,
        })
    }
}

impl crossvs_servo_host::VehicleLink for IpcLink {
    fn state(&mut self, now_ns: u64) -> Result<VehicleState, crossvs_servo_host::LinkError> {
        while let Ok(Some(s)) = self.states.receive() {
            self.latest = Some(*s.payload());
        }
        match self.latest {
            Some(s) if now_ns.saturating_sub(s.time_ns) <= self.timeout_ns => Ok(s),
            Some(s) => Err(crossvs_servo_host::LinkError::StateTimeout {
                age_ns: now_ns.saturating_sub(s.time_ns),
            }),
            None => Err(crossvs_servo_host::LinkError::Down),
        }
    }

    fn send(&mut self, c: &VelocityCommand) -> Result<(), crossvs_servo_host::LinkError> {
        if c.frame != self.frame {
            return Err(crossvs_servo_host::LinkError::Refused(
                shm_schemas::CommandRefusal::WrongFrame {
                    expected: self.frame,
                    found: c.frame,
                },
            ));
        }
        if self.commands.send(c) {
            Ok(())
        } else {
            Err(crossvs_servo_host::LinkError::Down)
        }
    }

    fn hold(&mut self, now_ns: u64) -> Result<(), crossvs_servo_host::LinkError> {
        let c = VelocityCommand::hold(now_ns, self.frame);
        self.send(&c)
    }
}
