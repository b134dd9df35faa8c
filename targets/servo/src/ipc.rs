//! iceoryx2 ports of the servo process: KeypointFrames in, Telemetry and (in simulation)
//! GroundTruthPose out. Services use iceoryx2's default QoS so that any process opening
//! them (perception, monitors, the synthetic camera) agrees.

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use shm_schemas::{GroundTruthPose, KeypointFrame, Telemetry};

use crate::config::ServiceNames;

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

/// Opens (or creates) a publish-subscribe service of `T` with the default QoS.
pub fn publisher<T: std::fmt::Debug + ZeroCopySend + 'static>(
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

/// Opens (or creates) a publish-subscribe service of `T` and subscribes.
pub fn subscriber<T: std::fmt::Debug + ZeroCopySend + 'static>(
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

/// The servo process's ports.
pub struct ServoPorts {
    /// Keeps the node alive.
    pub node: Node<ipc::Service>,
    /// KeypointFrames from perception.
    pub keypoints: Subscriber<ipc::Service, KeypointFrame, ()>,
    /// Telemetry out.
    pub telemetry: Publisher<ipc::Service, Telemetry, ()>,
    /// The simulated vehicle's true pose out (simulated links only).
    pub ground_truth: Option<Publisher<ipc::Service, GroundTruthPose, ()>>,
    /// Samples iceoryx2 refused to send or receive, since start.
    pub errors: u64,
}

impl ServoPorts {
    /// Opens the servo's services.
    pub fn open(
        node_name: &str,
        names: &ServiceNames,
        ground_truth: bool,
    ) -> Result<Self, IpcError> {
        let node = create_node(node_name)?;
        let keypoints = subscriber::<KeypointFrame>(&node, &names.keypoints)?;
        let telemetry = publisher::<Telemetry>(&node, &names.telemetry)?;
        let ground_truth = if ground_truth {
            Some(publisher::<GroundTruthPose>(&node, &names.ground_truth)?)
        } else {
            None
        };
        Ok(Self {
            node,
            keypoints,
            telemetry,
            ground_truth,
            errors: 0,
        })
    }

    /// Hands every waiting KeypointFrame to `f`, oldest first.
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
