//! iceoryx2 services of a rig run: names and the one place their QoS is set.
//!
//! A run with prefix `P` uses, all under `quadrig/P/`:
//!
//! | service                     | pattern   | writer   | readers  |
//! |-----------------------------|-----------|----------|----------|
//! | `plant_state`               | pub-sub + event | plant | ctrl |
//! | `control_cmd`               | pub-sub + event | ctrl  | mixer |
//! | `motor_cmd`                 | pub-sub + event | mixer | plant |
//! | `status`                    | pub-sub   | the three processes | the starter |
//! | `command`                   | pub-sub (history 1) | the starter | the three processes |
//!
//! The event services carry the same names as their pub-sub partners (iceoryx2 keeps them
//! apart by messaging pattern). Every process builds every service through the functions
//! below, so the QoS always agrees.

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

/// Subscriber queue depth of the data topics.
pub const DATA_BUFFER: usize = 8;

/// Setting up an iceoryx2 node, service or port failed.
#[derive(Debug, thiserror::Error)]
pub enum IpcSetupError {
    /// The service or node name is invalid.
    #[error("invalid iceoryx2 name `{name}`: {reason}")]
    Name {
        /// The name.
        name: String,
        /// Why.
        reason: String,
    },
    /// Creating the node failed.
    #[error("creating the iceoryx2 node `{name}`: {reason}")]
    Node {
        /// Node name.
        name: String,
        /// Why.
        reason: String,
    },
    /// Opening or creating a service failed.
    #[error("opening iceoryx2 service `{service}`: {reason}")]
    Service {
        /// Service name.
        service: String,
        /// Why.
        reason: String,
    },
    /// Creating a port failed.
    #[error("creating a port on `{service}`: {reason}")]
    Port {
        /// Service name.
        service: String,
        /// Why.
        reason: String,
    },
}

/// The full service name of `leaf` in run `prefix`.
pub fn service_name(prefix: &str, leaf: &str) -> String {
    format!("quadrig/{prefix}/{leaf}")
}

/// Creates a node with iceoryx2's own signal handling disabled (see [`super::signals`]).
pub fn node(name: &str) -> Result<Node<ipc::Service>, IpcSetupError> {
    let n: NodeName = name.try_into().map_err(|e| IpcSetupError::Name {
        name: name.into(),
        reason: format!("{e:?}"),
    })?;
    NodeBuilder::new()
        .name(&n)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| IpcSetupError::Node {
            name: name.into(),
            reason: format!("{e:?}"),
        })
}

fn sname(full: &str) -> Result<ServiceName, IpcSetupError> {
    ServiceName::new(full).map_err(|e| IpcSetupError::Name {
        name: full.into(),
        reason: format!("{e:?}"),
    })
}

/// QoS class of a pub-sub service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Qos {
    /// Data topics: one writer, a few readers, a queue of [`DATA_BUFFER`], no history.
    Data,
    /// Status: many writers (the three processes), a deep queue.
    Status,
    /// Commands: one writer, history 1 so a late reader gets the newest command.
    Command,
}

type PubSub<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;

/// Opens (or creates) the pub-sub service `leaf` of run `prefix` with the QoS of `qos`.
pub fn pubsub<T: core::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    prefix: &str,
    leaf: &str,
    qos: Qos,
) -> Result<PubSub<T>, IpcSetupError> {
    let full = service_name(prefix, leaf);
    let (pubs, subs, buf, hist) = match qos {
        Qos::Data => (2, 4, DATA_BUFFER, 0),
        Qos::Status => (8, 4, 256, 0),
        Qos::Command => (2, 8, 4, 1),
    };
    node.service_builder(&sname(&full)?)
        .publish_subscribe::<T>()
        .max_publishers(pubs)
        .max_subscribers(subs)
        .subscriber_max_buffer_size(buf)
        .history_size(hist)
        .subscriber_max_borrowed_samples(2)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| IpcSetupError::Service {
            service: full,
            reason: format!("{e:?}"),
        })
}

/// Opens (or creates) the event service `leaf` of run `prefix`.
pub fn event(
    node: &Node<ipc::Service>,
    prefix: &str,
    leaf: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, IpcSetupError> {
    let full = service_name(prefix, leaf);
    node.service_builder(&sname(&full)?)
        .event()
        .max_notifiers(4)
        .max_listeners(4)
        .open_or_create()
        .map_err(|e| IpcSetupError::Service {
            service: full,
            reason: format!("{e:?}"),
        })
}

fn port_err(prefix: &str, leaf: &str, e: impl core::fmt::Debug) -> IpcSetupError {
    IpcSetupError::Port {
        service: service_name(prefix, leaf),
        reason: format!("{e:?}"),
    }
}

/// A publisher on `leaf`.
pub fn publisher<T: core::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    prefix: &str,
    leaf: &str,
    qos: Qos,
) -> Result<Publisher<ipc::Service, T, ()>, IpcSetupError> {
    pubsub::<T>(node, prefix, leaf, qos)?
        .publisher_builder()
        .create()
        .map_err(|e| port_err(prefix, leaf, e))
}

/// A subscriber on `leaf`.
pub fn subscriber<T: core::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    prefix: &str,
    leaf: &str,
    qos: Qos,
) -> Result<Subscriber<ipc::Service, T, ()>, IpcSetupError> {
    pubsub::<T>(node, prefix, leaf, qos)?
        .subscriber_builder()
        .create()
        .map_err(|e| port_err(prefix, leaf, e))
}

/// A notifier on the event service `leaf`.
pub fn notifier(
    node: &Node<ipc::Service>,
    prefix: &str,
    leaf: &str,
) -> Result<Notifier<ipc::Service>, IpcSetupError> {
    event(node, prefix, leaf)?
        .notifier_builder()
        .create()
        .map_err(|e| port_err(prefix, leaf, e))
}

/// A listener on the event service `leaf`.
pub fn listener(
    node: &Node<ipc::Service>,
    prefix: &str,
    leaf: &str,
) -> Result<Listener<ipc::Service>, IpcSetupError> {
    event(node, prefix, leaf)?
        .listener_builder()
        .create()
        .map_err(|e| port_err(prefix, leaf, e))
}

/// Removes the stale resources of every dead iceoryx2 node on this machine (nodes whose
/// process died without cleaning up, e.g. after `kill -9`). Returns (removed, failed).
pub fn cleanup_dead_nodes() -> (usize, usize) {
    let mut removed = 0;
    let mut failed = 0;
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            match view.try_remove_stale_resources() {
                Ok(_) => removed += 1,
                Err(_) => failed += 1,
            }
        }
        CallbackProgression::Continue
    });
    (removed, failed)
}

/// Sets iceoryx2's console log level from `IOX2_LOG_LEVEL`, default `Error` (quiet).
pub fn quiet_logs() {
    set_log_level_from_env_or(LogLevel::Error);
}
