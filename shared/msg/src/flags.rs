//! Flag bits shared by the telemetry: each topic type's `flags` word.

/// Plant: the vehicle rests on the ground plane.
pub const ON_GROUND: u32 = 1 << 0;
/// Plant: the vehicle hit the ground too hard.
pub const CRASHED: u32 = 1 << 1;
/// Any message: the input used this cycle had no new sequence number.
pub const STALE: u32 = 1 << 2;
/// Any message: a sequence gap was seen on the input this cycle.
pub const LOST: u32 = 1 << 3;
/// Any process: this cycle's work ended after its deadline.
pub const MISSED: u32 = 1 << 4;
/// Mixer: at least one motor was clamped.
pub const SATURATED: u32 = 1 << 5;
/// Mixer: this period's command was invalid (not finite, outside the failsafe's
/// envelope, or mixing to non-finite speeds) and was not used; it engages the failsafe.
/// Controller: the state held a non-finite value, or the wrench computed from it was
/// not finite; the last valid command (hover if none yet) went out instead.
pub const REJECTED: u32 = 1 << 6;
/// Mixer: the failsafe is engaged and this motor command is its output
/// (the core's `quadrig::failsafe`).
pub const FAILSAFE: u32 = 1 << 7;
/// Mixer, with FAILSAFE: it engaged because the commands went stale (without this bit:
/// because a command was invalid).
pub const FAILSAFE_STALE: u32 = 1 << 8;
/// Controller: it re-initialised its memories this cycle (fresh laws, filters at the
/// measured attitude): the plant's time went backwards or its sequence restarted (a
/// plant restart), a gap was longer than `control::MAX_GAP_S`, or its output was not
/// finite (then with REJECTED).
pub const RESET: u32 = 1 << 9;
/// Plant: no fresh motor command for the command age limit's periods; the safe output
/// (every motor at its lower limit) was applied instead.
pub const CMD_EXPIRED: u32 = 1 << 10;
/// Plant, over a bridge: no fresh state has come from the far end for the bridge's link
/// timeout; the state is the newest one held. It engages the mixer's failsafe, and the
/// plant process ends the run a few periods later, naming the link. Mixer, with
/// FAILSAFE: it engaged because of that.
pub const LINK_LOST: u32 = 1 << 11;
/// A realtime plant cycle run at once, its slot already begun when the cycle before it
/// ended (after a stall: no wake-up, the plant catching up). Its lateness is kept apart
/// from the wake-ups (`catch_up_ns`).
pub const CATCH_UP: u32 = 1 << 12;
