//! MAVLink 2 message signing for the PX4 bridge, off by default (simulators do not sign):
//! with `--link-auth key` every frame the rig sends is signed with the link key
//! ([`crate::LinkKey`], the 32-byte MAVLink secret key), and every frame it receives must
//! carry a valid signature with a timestamp newer than the last of its stream; an unsigned
//! frame, one of another key and a replayed one are dropped and counted
//! (`unauthenticated`). The signing itself is the `mavlink` crate's
//! (`mav2-message-signing`: SHA-256, 48-bit signature, 48-bit timestamp in 10 us since
//! 2015), per the MAVLink message signing specification.

use crate::key::LinkKey;
use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, SigningConfig, SigningData};

/// The signing link id the rig's frames carry.
pub const LINK_ID: u8 = 0;

/// One link's signing state: the key and the newest timestamps seen and sent.
pub struct Signing(SigningData);

impl std::fmt::Debug for Signing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Signing(..)")
    }
}

impl Signing {
    /// Signs every frame sent with `key` and accepts only frames signed with it.
    pub fn new(key: &LinkKey) -> Self {
        Signing(SigningData::from_config(SigningConfig::new(
            *key.bytes(),
            LINK_ID,
            true,
            false,
        )))
    }

    /// Appends `msg` to `buf` as one signed MAVLink 2 frame with `header`.
    pub fn encode(&self, buf: &mut Vec<u8>, header: MavHeader, msg: &MavMessage) {
        // Writing into a Vec cannot fail.
        let _ = mavlink::write_v2_msg_signed(buf, header, msg, Some(&self.0));
    }

    /// Whether `frame` (one complete frame, its checksum already checked) is a MAVLink 2
    /// frame signed with the key whose timestamp is newer than its stream's last: a
    /// MAVLink 1 frame, an unsigned one, one of another key and a replayed one are not.
    pub fn verify(&self, frame: &[u8]) -> bool {
        let n = mavlink::consts::MAX_FRAME_SIZE;
        if frame.first() != Some(&mavlink::MAV_STX_V2) || frame.len() > n {
            return false;
        }
        let mut raw = [0u8; mavlink::consts::MAX_FRAME_SIZE];
        raw[..frame.len()].copy_from_slice(frame);
        let raw = MAVLinkV2MessageRaw::from_bytes_unparsed(raw);
        raw.incompatibility_flags() & mavlink::consts::v2::IFLAG_SIGNED != 0
            && self.0.verify_signature(&raw)
    }
}

/// Appends `msg` to `buf` as one MAVLink 2 frame from system 1, component 1 (the
/// autopilot), signed when `signing` is given.
pub fn encode(buf: &mut Vec<u8>, seq: u8, msg: &MavMessage, signing: Option<&Signing>) {
    match signing {
        Some(s) => s.encode(
            buf,
            MavHeader {
                system_id: 1,
                component_id: 1,
                sequence: seq,
            },
            msg,
        ),
        None => crate::px4::encode(buf, seq, msg),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::px4::Framer;
    use mavlink::dialects::common::{MavAutopilot, MavModeFlag, MavState, MavType, HEARTBEAT_DATA};

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn signed(s: &Signing, seq: u8) -> Vec<u8> {
        let mut b = Vec::new();
        encode(&mut b, seq, &heartbeat(), Some(s));
        b
    }

    #[test]
    fn a_signed_frame_verifies_once_with_its_key_only() {
        let key = LinkKey::generate().unwrap();
        let tx = Signing::new(&key);
        let f = signed(&tx, 0);
        // 13 signature bytes after the checksum, the signed flag set.
        assert_eq!(f[2] & 1, 1);
        let rx = Signing::new(&key);
        assert!(rx.verify(&f));
        assert!(!rx.verify(&f), "a replayed frame verified");
        assert!(rx.verify(&signed(&tx, 1)), "the next frame of the stream");
        let other = Signing::new(&LinkKey::generate().unwrap());
        assert!(
            !other.verify(&signed(&tx, 2)),
            "a frame of another key verified"
        );
        let mut unsigned = Vec::new();
        encode(&mut unsigned, 3, &heartbeat(), None);
        assert!(!rx.verify(&unsigned), "an unsigned frame verified");
        // A flipped bit of the signature itself (the checksum does not cover it).
        let mut bad = signed(&tx, 4);
        let last = bad.len() - 1;
        bad[last] ^= 1;
        assert!(!rx.verify(&bad));
    }

    #[test]
    fn a_signing_framer_drops_and_counts_what_does_not_verify() {
        let key = LinkKey::generate().unwrap();
        let tx = Signing::new(&key);
        let mut fr = Framer::new();
        fr.signing = Some(Signing::new(&key));
        let good = signed(&tx, 0);
        let mut unsigned = Vec::new();
        encode(&mut unsigned, 1, &heartbeat(), None);
        let forged = signed(&Signing::new(&LinkKey::generate().unwrap()), 2);
        for b in [&unsigned, &good, &forged, &good] {
            fr.push(b);
        }
        assert!(matches!(fr.next_message(), Some(MavMessage::HEARTBEAT(_))));
        assert!(fr.next_message().is_none());
        // The unsigned, the forged and the replayed frame; nothing counted malformed.
        assert_eq!((fr.good, fr.unauthenticated, fr.bad), (1, 3, 0));
        assert_eq!(fr.pending(), 0);
        // Without signing (the default) the framer takes signed and unsigned frames alike.
        let mut plain = Framer::new();
        plain.push(&unsigned);
        plain.push(&signed(&tx, 5));
        assert!(plain.next_message().is_some() && plain.next_message().is_some());
    }
}
