//! Decoders on arbitrary bytes: never panic, and whatever decodes re-encodes to the same
//! bytes (states always; commands when no value needs limiting).
#![no_main]

use a1_proto::{
    CrcAccept, CrcWrite, DecodeOptions, EncodeOptions, MAX_DATAGRAM_LEN, Robot, decode_cmd_with,
    decode_state_with, encode_cmd_with, encode_state_with,
};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let keep = EncodeOptions {
        crc: CrcWrite::Keep,
    };
    let mut out = [0u8; MAX_DATAGRAM_LEN];
    for robot in Robot::ALL {
        for crc in [CrcAccept::Plain, CrcAccept::Scrambled, CrcAccept::Either] {
            let opts = DecodeOptions { crc };
            if let Ok(state) = decode_state_with(robot, data, &opts) {
                let report = encode_state_with(&state, robot, &mut out, &keep)
                    .expect("a decoded state encodes");
                assert!(report.is_clean());
                assert_eq!(&out[..data.len()], data);
            }
            if let Ok(cmd) = decode_cmd_with(robot, data, &opts) {
                let report = encode_cmd_with(&cmd, robot, &mut out, &keep)
                    .expect("a decoded command encodes");
                if report.is_clean() {
                    assert_eq!(&out[..data.len()], data);
                }
            }
        }
    }
});
