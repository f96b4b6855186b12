//! quadrig: the pure core of a quadrotor hardware-in-the-loop rig.
//!
//! The modules follow the paper (Zhang et al., "Backstepping Sliding Mode Control
//! Algorithm for UAVs Based on Fractional-Order Theory") and `docs/equations.md`:
//!
//! - [`model`]: airframes, eq. 1 and rigid-body dynamics, RK4 (section 2);
//! - [`mixer`]: eq. 2, its inverse, limits and saturation priority;
//! - [`failsafe`]: the mixer's safety layer (hold, land, cut on stale or invalid commands);
//! - [`bridge`]: the `[bridge]` section: motor channels, actuator laws, PWM, home;
//! - [`frames`]: ENU/FLU against NED/FRD, quaternions, rates, geodetic (the bridges);
//! - [`fractional`]: Grunwald-Letnikov and Oustaloup operators (section 3);
//! - [`control`]: channel laws, attitude solving, command filter, PID (section 4);
//! - [`scenario`], [`metrics`]: references and IAE / ISE / settling time (section 5);
//! - [`node`]: the three nodes, one pure `step` each; [`sim`]: them chained in one process.
//! - [`campaign`]: tuning cost, Monte Carlo distributions, gain vectors, statistics.
//!
//! Nothing here reads a clock, a file or a socket, and nothing here depends on a transport:
//! the process side (iceoryx2 ports, scheduling, timing histograms, the loops) is the
//! separate `quadrig-runtime` crate.

#![forbid(unsafe_code)]

pub mod bridge;
pub mod campaign;
pub mod config;
pub mod control;
pub mod disturbance;
pub mod failsafe;
pub mod fractional;
pub mod frames;
pub mod metrics;
pub mod mixer;
pub mod model;
pub mod node;
pub mod scenario;
pub mod sim;
pub mod telemetry;
