//! iceoryx2 services of a rig run: names and the one place their QoS is set.
//!
//! A run with prefix `P` uses, all under `quadrig/P/` (the data topics under `quadrig/P/v<ABI>/`,
//! [`data_service_name`]):
//!
//! | service       | pattern             | writers (at most)       | readers (at most) |
//! |---------------|---------------------|-------------------------|-------------------|
//! | `plant_state` | pub-sub + event     | plant (1)               | ctrl (4)          |
//! | `control_cmd` | pub-sub + event     | ctrl (1)                | mixer (4)         |
//! | `motor_cmd`   | pub-sub + event     | mixer (1)               | plant (4)         |
//! | `status`      | pub-sub             | the three processes (3) | the starter (4)   |
//! | `command`     | pub-sub (history 1) | the starter (1)         | the three processes (8) |
//!
//! The event services carry the same names as their pub-sub partners (iceoryx2 keeps them
//! apart by messaging pattern); each has one notifier, the topic's writer. Every process
//! builds every service through the functions below ([`Qos`]), so the settings agree. A
//! publisher beyond the limit fails with [`IpcSetupError::Taken`]: a second run on the same
//! prefix cannot write into the first. The spare readers are for a second reader of a topic
//! and a live view. A process killed with `kill -9` leaves its ports registered until its
//! dead node is cleaned ([`cleanup_dead_nodes`]); the shells and the launcher clean before
//! they open any port, so a restarted process gets its role's publisher back.

use iceoryx2::node::{NodeCleanupFailure, NodeView};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::{Notifier, NotifierCreateError};
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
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
    /// The service already has every port of this kind its QoS allows: another process,
    /// most likely of another run on the same prefix, holds it.
    #[error("{}", taken(service, kind, *max))]
    Taken {
        /// Service name.
        service: String,
        /// `publisher`, `subscriber` or `notifier`.
        kind: &'static str,
        /// The limit.
        max: usize,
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

fn taken(service: &str, kind: &str, max: usize) -> String {
    let what = match kind {
        "publisher" => "publishes",
        "notifier" => "notifies",
        _ => "reads",
    };
    if max == 1 {
        format!("another process already {what} `{service}` (one {kind} allowed; is another run using this prefix?)")
    } else {
        format!("`{service}` already has its {max} {kind}s (is another run using this prefix?)")
    }
}

/// The full service name of `leaf` in run `prefix`: the handshake's services (`status`,
/// `command`, and the relay's `foreign/hello`), whose layouts never change.
pub fn service_name(prefix: &str, leaf: &str) -> String {
    format!("quadrig/{prefix}/{leaf}")
}

/// The full service name of the data service `leaf` (a topic, or the relay's request and
/// reply) in run `prefix`: under the ABI version ([`quadrig_msg::ABI_VERSION`]), so that a
/// process of another version opens services of its own, never a layout it does not know,
/// and reaches the handshake, which refuses it naming both versions.
pub fn data_service_name(prefix: &str, leaf: &str) -> String {
    format!("quadrig/{prefix}/v{}/{leaf}", quadrig_msg::ABI_VERSION)
}

/// The full name of `leaf` under `qos`: data services versioned, the others not.
fn full_name(prefix: &str, leaf: &str, qos: Qos) -> String {
    match qos {
        Qos::Data => data_service_name(prefix, leaf),
        Qos::Status | Qos::Command => service_name(prefix, leaf),
    }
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
    /// Data topics: one writer, up to 4 readers, a queue of [`DATA_BUFFER`], no history.
    Data,
    /// Status: three writers (one per process), up to 4 readers, a deep queue.
    Status,
    /// Commands: one writer (the starter), history 1 so a late reader gets the newest
    /// command.
    Command,
}

/// Limits and queues of one [`Qos`] class.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QosLimits {
    /// Most publishers at once.
    pub max_publishers: usize,
    /// Most subscribers at once.
    pub max_subscribers: usize,
    /// Subscriber queue depth.
    pub buffer: usize,
    /// Samples a late subscriber still gets.
    pub history: usize,
}

impl Qos {
    /// The limits of this class.
    pub const fn limits(self) -> QosLimits {
        let (max_publishers, max_subscribers, buffer, history) = match self {
            Qos::Data => (1, 4, DATA_BUFFER, 0),
            Qos::Status => (3, 4, 256, 0),
            Qos::Command => (1, 8, 4, 1),
        };
        QosLimits {
            max_publishers,
            max_subscribers,
            buffer,
            history,
        }
    }
}

/// Notifiers per event service: one, the topic's writer.
pub const MAX_NOTIFIERS: usize = 1;
/// Listeners per event service.
pub const MAX_LISTENERS: usize = 4;

type PubSub<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;

/// Opens (or creates) the pub-sub service `leaf` of run `prefix` with the QoS of `qos`.
pub fn pubsub<T: core::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    prefix: &str,
    leaf: &str,
    qos: Qos,
) -> Result<PubSub<T>, IpcSetupError> {
    let full = full_name(prefix, leaf, qos);
    let l = qos.limits();
    node.service_builder(&sname(&full)?)
        .publish_subscribe::<T>()
        .max_publishers(l.max_publishers)
        .max_subscribers(l.max_subscribers)
        .subscriber_max_buffer_size(l.buffer)
        .history_size(l.history)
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
    let full = data_service_name(prefix, leaf);
    node.service_builder(&sname(&full)?)
        .event()
        .max_notifiers(MAX_NOTIFIERS)
        .max_listeners(MAX_LISTENERS)
        .open_or_create()
        .map_err(|e| IpcSetupError::Service {
            service: full,
            reason: format!("{e:?}"),
        })
}

fn port_err(service: String, e: impl core::fmt::Debug) -> IpcSetupError {
    IpcSetupError::Port {
        service,
        reason: format!("{e:?}"),
    }
}

fn taken_err(service: String, kind: &'static str, max: usize) -> IpcSetupError {
    IpcSetupError::Taken { service, kind, max }
}

/// A publisher on `leaf`; [`IpcSetupError::Taken`] when the service has all the publishers
/// its QoS allows.
pub fn publisher<T: core::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    prefix: &str,
    leaf: &str,
    qos: Qos,
) -> Result<Publisher<ipc::Service, T, ()>, IpcSetupError> {
    pubsub::<T>(node, prefix, leaf, qos)?
        .publisher_builder()
        .create()
        .map_err(|e| match e {
            PublisherCreateError::ExceedsMaxSupportedPublishers => taken_err(
                full_name(prefix, leaf, qos),
                "publisher",
                qos.limits().max_publishers,
            ),
            e => port_err(full_name(prefix, leaf, qos), e),
        })
}

/// A subscriber on `leaf`; [`IpcSetupError::Taken`] when the service has all the
/// subscribers its QoS allows.
pub fn subscriber<T: core::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    prefix: &str,
    leaf: &str,
    qos: Qos,
) -> Result<Subscriber<ipc::Service, T, ()>, IpcSetupError> {
    pubsub::<T>(node, prefix, leaf, qos)?
        .subscriber_builder()
        .create()
        .map_err(|e| match e {
            SubscriberCreateError::ExceedsMaxSupportedSubscribers => taken_err(
                full_name(prefix, leaf, qos),
                "subscriber",
                qos.limits().max_subscribers,
            ),
            e => port_err(full_name(prefix, leaf, qos), e),
        })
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
        .map_err(|e| match e {
            NotifierCreateError::ExceedsMaxSupportedNotifiers => {
                taken_err(data_service_name(prefix, leaf), "notifier", MAX_NOTIFIERS)
            }
            e => port_err(data_service_name(prefix, leaf), e),
        })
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
        .map_err(|e| port_err(data_service_name(prefix, leaf), e))
}

/// An iceoryx2 node as [`cleanup`] found it.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct NodeInfo {
    /// The node's name (`quadrig-<role>-<pid>`, `quadrig-rig-<pid>`; empty if unnamed or
    /// unreadable).
    pub name: String,
    /// The process that created it (0 if unknown).
    pub pid: i64,
    /// That process's executable (empty if unknown).
    pub executable: String,
    /// Why its resources could not be removed (dead nodes only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// What [`cleanup`] found and did.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct CleanupReport {
    /// Dead nodes whose stale resources this call removed.
    pub removed: Vec<NodeInfo>,
    /// Dead nodes whose resources could not be removed (each with its error).
    pub failed: Vec<NodeInfo>,
    /// Dead nodes that another process cleaned meanwhile (or is cleaning).
    pub cleaned_elsewhere: usize,
    /// Live nodes, left alone.
    pub alive: Vec<NodeInfo>,
    /// Nodes iceoryx2 called dead whose process is still running (or whose pid was reused),
    /// left alone.
    pub running: Vec<NodeInfo>,
    /// Nodes this user may not inspect (another user's), left alone.
    pub inaccessible: usize,
    /// Nodes in an undefined state (half created or removed), left alone.
    pub undefined: usize,
}

fn node_info<V: NodeView>(view: &V) -> NodeInfo {
    // The pid is part of the node id, so it is known even when the details are not.
    let id_pid = view
        .id()
        .pid::<ipc::Service>()
        .map_or(0, |p| i64::from(p.value()));
    match view.details() {
        Some(d) => NodeInfo {
            name: d.name().as_str().to_string(),
            pid: i64::from(d.process_id().value()),
            executable: d.executable().to_string(),
            error: None,
        },
        None => NodeInfo {
            name: String::new(),
            pid: id_pid,
            executable: String::new(),
            error: None,
        },
    }
}

/// Whether process `pid` exists and is not a zombie.
fn running(pid: i64) -> bool {
    let Ok(pid) = i32::try_from(pid) else {
        return false;
    };
    if pid <= 0 {
        return false;
    }
    if let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        return stat
            .rsplit_once(')')
            .is_some_and(|(_, rest)| !matches!(rest.trim_start().chars().next(), Some('Z' | 'X')));
    }
    // SAFETY: kill with signal 0 only checks that the pid exists.
    unsafe { libc::kill(pid, 0) == 0 || *libc::__errno_location() == libc::EPERM }
}

/// Removes the stale resources of every dead iceoryx2 node of this machine's iceoryx2 domain
/// (nodes whose process died without cleaning up, e.g. after `kill -9`) and reports what it
/// found. Live nodes are only listed. Creates no node of its own (iceoryx2 cleans dead
/// nodes whenever a node is created, which would hide what this call removed).
///
/// As a second check, a node is cleaned only when iceoryx2 calls it dead *and* the process
/// that created it (its pid is in the node id) is gone or a zombie; otherwise it is listed
/// in [`CleanupReport::running`] and left alone (a reused pid keeps a dead node until that
/// process ends).
///
/// iceoryx2 0.10 cannot always clean a node whose process was killed while it was still
/// setting up its ports (a port tag without its port is left behind): such a node stays in
/// [`CleanupReport::failed`] with iceoryx2's error.
pub fn cleanup() -> Result<CleanupReport, IpcSetupError> {
    let mut rep = CleanupReport::default();
    Node::<ipc::Service>::list(Config::global_config(), |state| {
        match state {
            NodeState::Alive(view) => rep.alive.push(node_info(&view)),
            NodeState::Inaccessible(_) => rep.inaccessible += 1,
            NodeState::Undefined(_) => rep.undefined += 1,
            NodeState::Dead(view) => {
                let mut info = node_info(&view);
                if running(info.pid) {
                    rep.running.push(info);
                    return CallbackProgression::Continue;
                }
                match view.try_remove_stale_resources() {
                    Ok(()) => rep.removed.push(info),
                    Err(
                        NodeCleanupFailure::ResourcesAlreadyCleanedUp
                        | NodeCleanupFailure::AnotherInstanceIsCleaningUpTheNode,
                    ) => rep.cleaned_elsewhere += 1,
                    Err(e) => {
                        info.error = Some(format!("{e:?}"));
                        rep.failed.push(info);
                    }
                }
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| IpcSetupError::Node {
        name: "(listing all nodes)".into(),
        reason: format!("{e:?}"),
    })?;
    Ok(rep)
}

/// Removes the stale resources of every dead iceoryx2 node (see [`cleanup`]). Returns
/// (removed, failed); a failure to list counts as nothing removed.
pub fn cleanup_dead_nodes() -> (usize, usize) {
    cleanup().map_or((0, 0), |r| (r.removed.len(), r.failed.len()))
}

/// Sets iceoryx2's console log level from `IOX2_LOG_LEVEL`, default `Error` (quiet).
pub fn quiet_logs() {
    set_log_level_from_env_or(LogLevel::Error);
}
