//! PX4's simulator MAVLink interface, with the rig in the autopilot's place (not built yet).

use super::{BridgeOptions, BridgeSetupError};
use quadrig::config::RunConfig;
use quadrig::msg::{MotorCmd, PlantState};
use quadrig::node::{BackendError, PlantBackend};

/// The plant behind PX4's simulator MAVLink interface.
pub struct Px4Bridge;

impl Px4Bridge {
    /// Connects to the far end at `addr`.
    pub fn connect(
        addr: &str,
        _cfg: &RunConfig,
        _opts: &BridgeOptions,
    ) -> Result<Self, BridgeSetupError> {
        Err(BridgeSetupError::Config {
            backend: "px4",
            what: format!("not built yet (address {addr})"),
        })
    }
}

impl PlantBackend for Px4Bridge {
    fn step(&mut self, _cmd: Option<&MotorCmd>) -> Result<PlantState, BackendError> {
        Err(BackendError::Link("not built yet".into()))
    }
}
