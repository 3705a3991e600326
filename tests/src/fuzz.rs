//! The bodies of the fuzz targets in `fuzz/`, one function per decoder that takes bytes
//! from outside: the wire messages, the E-puck2 packet reader, the bundle manifest and the
//! ONNX validation of an uploaded model. `cargo fuzz` drives them with the nightly
//! toolchain; `tests/tests/fuzz_corpus.rs` runs every committed corpus input through them on
//! stable, so each input the fuzzer found interesting stays a regression test.
//!
//! Each function panics only on a broken invariant (a decoded message that does not
//! re-encode to itself, a packet reader that loses bytes), never on bad input: bad input
//! is an `Err`, and a panic is a bug.

use hcswarm_adapters::epuck::protocol::{COMMAND_SIZE, Command, PacketReader, RobotPacket};
use hcswarm_bundle::{BundleFiles, Manifest, sha256_hex};
use hcswarm_core::{
    ActionMsg, EpisodeMsg, ObservationMsg, PerceptMsg, PoseMsg, SceneMsg, SimStateMsg, StatusMsg,
    WheelCommandMsg, WireMessage,
};
use hcswarm_inference::Engine;
use std::collections::BTreeMap;

/// A fuzz target's body.
pub type Target = fn(&[u8]);

/// The fuzz targets, by the name of their corpus directory.
pub const TARGETS: [(&str, Target); 4] = [
    ("wire_messages", wire_messages),
    ("epuck_packets", epuck_packets),
    ("manifest", manifest),
    ("onnx_model", onnx_model),
];

/// Every wire message type decodes the bytes or refuses them; what decodes re-encodes to
/// a payload that decodes to the same message.
pub fn wire_messages(data: &[u8]) {
    fn round_trip<T: WireMessage + PartialEq + std::fmt::Debug>(data: &[u8]) {
        if let Ok(msg) = T::from_bytes(data) {
            let again = T::from_bytes(&msg.to_bytes()).expect("a decoded message re-decodes");
            // NaN != NaN: compare the encodings, which are canonical.
            assert_eq!(again.to_bytes(), msg.to_bytes(), "{} round trip", T::KIND);
        }
    }
    round_trip::<ObservationMsg>(data);
    round_trip::<ActionMsg>(data);
    round_trip::<WheelCommandMsg>(data);
    round_trip::<PerceptMsg>(data);
    round_trip::<PoseMsg>(data);
    round_trip::<StatusMsg>(data);
    round_trip::<SimStateMsg>(data);
    round_trip::<EpisodeMsg>(data);
    round_trip::<SceneMsg>(data);
}

/// The robot's byte stream, cut into reads by the first byte: every byte is either part
/// of a packet or reported as unknown, and the same stream read whole gives the same
/// packets. Command packets decode or are refused.
pub fn epuck_packets(data: &[u8]) {
    let Some((&cut, stream)) = data.split_first() else {
        return;
    };
    let read = |chunk: usize| {
        let mut reader = PacketReader::new();
        let mut out = Vec::new();
        for piece in stream.chunks(chunk.max(1)) {
            reader.feed(piece);
            loop {
                match reader.next_packet() {
                    Ok(Some(p)) => out.push(Ok(p)),
                    Ok(None) => break,
                    Err(unknown) => out.push(Err(unknown)),
                }
            }
        }
        (out, reader.pending())
    };
    let (split, left) = read(usize::from(cut));
    let (whole, left_whole) = read(stream.len());
    assert_eq!(left, left_whole);
    assert_eq!(split, whole, "reads cut at {cut} bytes");
    let consumed: usize = whole
        .iter()
        .map(|p| match p {
            Ok(RobotPacket::Sensors(_)) => 1 + hcswarm_adapters::epuck::protocol::SENSORS_SIZE,
            Ok(RobotPacket::Image(img)) => 1 + img.len(),
            Ok(RobotPacket::Empty) | Err(_) => 1,
        })
        .sum();
    assert_eq!(consumed + left, stream.len(), "no byte lost or invented");
    for window in stream.windows(COMMAND_SIZE).take(64) {
        let bytes: &[u8; COMMAND_SIZE] = window.try_into().expect("window size");
        if let Some(c) = Command::decode(bytes) {
            // Encoding clamps the speeds to the firmware's limit; it still decodes.
            assert!(Command::decode(&c.encode()).is_some());
        }
    }
}

/// A manifest parses and validates, or is refused; what validates serialises and parses
/// back to itself.
pub fn manifest(data: &[u8]) {
    let Ok(m) = serde_json::from_slice::<Manifest>(data) else {
        return;
    };
    if m.validate().is_ok() {
        let again: Manifest =
            serde_json::from_slice(&serde_json::to_vec(&m).expect("serialises")).expect("parses");
        assert!(again.validate().is_ok());
        assert_eq!(again.required_files(), m.required_files());
    }
}

/// An uploaded model: the bytes as the actor of an otherwise valid MAPPO bundle go through
/// the policy server's whole validation (protobuf, contract, tract's optimisation, trial
/// inference at every batch size), which accepts them or says why, and never panics.
pub fn onnx_model(data: &[u8]) {
    let spec = hcswarm_bundle::fixtures::FixtureSpec::mappo(
        "fuzz",
        "1",
        hcswarm_core::Task::Rendezvous,
        1,
    );
    let mut manifest = spec.manifest();
    manifest
        .files
        .insert("actor.onnx".to_owned(), sha256_hex(data));
    let files = BTreeMap::from([("actor.onnx".to_owned(), data.to_vec())]);
    if let Ok(bundle) = BundleFiles::verify(manifest, files) {
        let _ = Engine::load(&bundle, None);
    }
}
