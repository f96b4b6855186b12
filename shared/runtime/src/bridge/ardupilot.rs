//! ArduPilot's JSON interface, with the rig in the autopilot's place (not built yet).

use super::{BridgeOptions, BridgeSetupError};
use quadrig::config::RunConfig;
use quadrig::msg::{MotorCmd, PlantState};
use quadrig::node::{BackendError, PlantBackend};

/// The plant behind ArduPilot's JSON interface.
pub struct ArdupilotBridge;

impl ArdupilotBridge {
    /// Connects to the far end at `addr`.
    pub fn connect(
        addr: &str,
        _cfg: &RunConfig,
        _opts: &BridgeOptions,
    ) -> Result<Self, BridgeSetupError> {
        Err(BridgeSetupError::Config {
            backend: "ardupilot",
            what: format!("not built yet (address {addr})"),
        })
    }
}

impl PlantBackend for ArdupilotBridge {
    fn step(&mut self, _cmd: Option<&MotorCmd>) -> Result<PlantState, BackendError> {
        Err(BackendError::Link("not built yet".into()))
    }
}
