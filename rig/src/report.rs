//! Reports: what the rig prints and draws from flights and campaigns.
//!
//! - [`table`]: the metrics table of one flight;
//! - [`paper`]: the paper's Table 2 and the tables that put our flights beside it;
//! - [`plot`]: the figures (flights, alpha study, latency percentiles, campaigns).

pub mod paper;
pub mod plot;
pub mod table;
