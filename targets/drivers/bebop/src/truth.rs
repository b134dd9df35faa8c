//! The emulators' true pose on iceoryx2 (`--iceoryx2`): one publisher of
//! [`GroundTruthPose`] on a service of that name, for the simulator's judge and camera. The
//! Bebop emulator and the MAVLink emulator (`crossvs-mavlink-emu`) both publish through it.
//! Without the `iceoryx2` feature there is no publisher: asking for one is the error that
//! says to rebuild.

#[cfg(feature = "iceoryx2")]
use iceoryx2::prelude::*;
use shm_schemas::GroundTruthPose;

/// Why the publisher could not be created or a pose not sent (iceoryx2's error, as text).
#[derive(Debug, thiserror::Error)]
#[error("ground truth on iceoryx2: {0}")]
pub struct TruthError(String);

#[cfg(feature = "iceoryx2")]
fn error(what: &str, e: impl std::fmt::Debug) -> TruthError {
    TruthError(format!("{what}: {e:?}"))
}

/// A publisher of the true pose on one service.
#[cfg(feature = "iceoryx2")]
pub struct TruthPublisher {
    _node: Node<ipc::Service>,
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, GroundTruthPose, ()>,
}

/// A publisher of the true pose: none can exist in a build without iceoryx2.
#[cfg(not(feature = "iceoryx2"))]
pub enum TruthPublisher {}

impl TruthPublisher {
    /// The publisher on `service` when `asked` (`--iceoryx2`), else none; in a build
    /// without the `iceoryx2` feature, asking is an error that says to rebuild.
    pub fn open_if(asked: bool, service: &str) -> Result<Option<Self>, TruthError> {
        if !asked {
            return Ok(None);
        }
        #[cfg(feature = "iceoryx2")]
        return Self::new(service).map(Some);
        #[cfg(not(feature = "iceoryx2"))]
        Err(TruthError(format!(
            "built without the `iceoryx2` feature, cannot publish on {service}: rebuild \
             with --features iceoryx2"
        )))
    }

    /// Opens (or creates) the service `service` (`shm_schemas::GROUND_TRUTH_SERVICE` by
    /// default) and a publisher on it.
    #[cfg(feature = "iceoryx2")]
    pub fn new(service: &str) -> Result<Self, TruthError> {
        let node = NodeBuilder::new()
            .create::<ipc::Service>()
            .map_err(|e| error("node", e))?;
        let name: ServiceName = service.try_into().map_err(|e| error("service name", e))?;
        let service = node
            .service_builder(&name)
            .publish_subscribe::<GroundTruthPose>()
            .open_or_create()
            .map_err(|e| error("service", e))?;
        let publisher = service
            .publisher_builder()
            .create()
            .map_err(|e| error("publisher", e))?;
        Ok(Self {
            _node: node,
            publisher,
        })
    }

    /// Sends one pose.
    #[cfg(feature = "iceoryx2")]
    pub fn publish(&self, pose: GroundTruthPose) -> Result<(), TruthError> {
        let sample = self.publisher.loan_uninit().map_err(|e| error("loan", e))?;
        sample
            .write_payload(pose)
            .send()
            .map_err(|e| error("send", e))?;
        Ok(())
    }

    /// Sends one pose (never called: no publisher exists in this build).
    #[cfg(not(feature = "iceoryx2"))]
    pub fn publish(&self, _pose: GroundTruthPose) -> Result<(), TruthError> {
        match *self {}
    }
}
