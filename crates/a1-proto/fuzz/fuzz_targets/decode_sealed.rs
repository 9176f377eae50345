//! Decoders past the CRC: the input is cut or zero-padded to each wire size and given a valid
//! CRC, so mutations reach the field decoders (a random datagram almost never has a valid
//! CRC). What decodes must re-encode to the same bytes (states always; commands when no value
//! needs limiting), the CRC included.
#![no_main]

use a1_proto::{
    CrcWrite, EncodeOptions, Kind, MAX_DATAGRAM_LEN, Robot, crc_coverage, crc32_words, decode_cmd,
    decode_state, encode_cmd_with, encode_state_with,
};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let keep = EncodeOptions {
        crc: CrcWrite::Keep,
    };
    let mut sealed = [0u8; MAX_DATAGRAM_LEN];
    let mut out = [0u8; MAX_DATAGRAM_LEN];
    for robot in Robot::ALL {
        for kind in [Kind::Cmd, Kind::State] {
            let len = robot.len(kind);
            let frame = &mut sealed[..len];
            frame.fill(0);
            let n = data.len().min(len);
            frame[..n].copy_from_slice(&data[..n]);
            let crc = crc32_words(&frame[..crc_coverage(len)]);
            frame[len - 4..].copy_from_slice(&crc.to_le_bytes());
            match kind {
                Kind::State => {
                    if let Ok(state) = decode_state(robot, frame) {
                        let report = encode_state_with(&state, robot, &mut out, &keep)
                            .expect("a decoded state encodes");
                        assert!(report.is_clean());
                        assert_eq!(&out[..len], &frame[..]);
                    }
                }
                Kind::Cmd => {
                    if let Ok(cmd) = decode_cmd(robot, frame) {
                        let report = encode_cmd_with(&cmd, robot, &mut out, &keep)
                            .expect("a decoded command encodes");
                        if report.is_clean() {
                            assert_eq!(&out[..len], &frame[..]);
                        }
                    }
                }
            }
        }
    }
});
