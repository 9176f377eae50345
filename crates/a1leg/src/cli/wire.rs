//! `a1leg wire`: decode a low-level datagram to JSON, or encode JSON to a datagram.
//!
//! The JSON is the serde form of `a1_proto::LowCmd` / `a1_proto::LowState` (SDK field names
//! in snake_case); decode output is accepted unchanged by encode.

use a1_proto::{
    CrcAccept, CrcWrite, DecodeOptions, EncodeOptions, EncodeReport, Kind, LowCmd, LowState,
    MAX_DATAGRAM_LEN, Robot, decode_cmd_with, decode_state_with, detect, encode_cmd_with,
    encode_state_with,
};
use anyhow::{Context, bail};
use std::io::{Read, Write};
use std::path::Path;

/// Subcommands of `a1leg wire`.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Print a datagram as JSON (every field). Command or state is told apart by length.
    ///
    /// The input is the raw datagram, or the same bytes as hex text (whitespace allowed).
    /// A bad datagram (wrong length, CRC, level flag, Go1 head) is an error naming what was
    /// found and what was expected (exit status 2).
    Decode {
        /// Wire variant: a1 or go1.
        #[arg(long, default_value = "a1")]
        robot: Robot,
        /// Which CRC convention to accept (scrambled: the Go1's optional CRC scrambling).
        #[arg(long, value_enum, default_value = "plain")]
        crc: CrcChoice,
        /// Datagram file, or `-` for standard input.
        input: String,
    },
    /// Write the datagram for a JSON command or state (as printed by `decode`).
    ///
    /// A JSON object with `motor_cmd` is a command, with `motor_state` a state. `crc` in the
    /// input is ignored (the CRC is computed) unless --keep-crc is given. Values that do not
    /// fit the wire's fixed point are limited, never wrapped, and listed on standard error.
    Encode {
        /// Wire variant: a1 or go1.
        #[arg(long, default_value = "a1")]
        robot: Robot,
        /// Write hex text (one line) instead of binary.
        #[arg(long)]
        hex: bool,
        /// Write the input's `crc` field as it is instead of computing the CRC (for making
        /// corrupt datagrams).
        #[arg(long, conflicts_with = "scrambled_crc")]
        keep_crc: bool,
        /// Write the Go1's scrambled CRC instead of the plain one.
        #[arg(long)]
        scrambled_crc: bool,
        /// JSON file, `-` for standard input, or the JSON text itself (starting with `{`).
        input: String,
    },
}

/// The CRC conventions `decode` accepts.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum CrcChoice {
    Plain,
    Scrambled,
    Either,
}

pub fn run(command: &Command) -> anyhow::Result<()> {
    match command {
        Command::Decode { robot, crc, input } => decode(*robot, *crc, input),
        Command::Encode {
            robot,
            hex,
            keep_crc,
            scrambled_crc,
            input,
        } => {
            let crc = if *keep_crc {
                CrcWrite::Keep
            } else if *scrambled_crc {
                CrcWrite::ComputeScrambled
            } else {
                CrcWrite::Compute
            };
            encode(*robot, *hex, crc, input)
        }
    }
}

fn read_input(input: &str) -> anyhow::Result<Vec<u8>> {
    let mut bytes = Vec::new();
    if input == "-" {
        std::io::stdin()
            .read_to_end(&mut bytes)
            .context("cannot read standard input")?;
    } else {
        bytes = std::fs::read(Path::new(input)).with_context(|| format!("cannot read {input}"))?;
    }
    Ok(bytes)
}

/// Hex text (digits and whitespace only) to bytes; `None` if `text` is not hex text. A real
/// datagram is never mistaken for hex: its level flag (0xFF) or Go1 head (0xFE) is not ASCII.
fn parse_hex(text: &[u8]) -> Option<anyhow::Result<Vec<u8>>> {
    let digits: Vec<u8> = text
        .iter()
        .copied()
        .filter(|b| !b.is_ascii_whitespace())
        .collect();
    if digits.is_empty() || !digits.iter().all(u8::is_ascii_hexdigit) {
        return None;
    }
    if !digits.len().is_multiple_of(2) {
        return Some(Err(anyhow::anyhow!(
            "hex input has an odd number of digits ({}), expected two per byte",
            digits.len()
        )));
    }
    let nibble = |d: u8| match d {
        b'0'..=b'9' => d - b'0',
        b'a'..=b'f' => d - b'a' + 10,
        _ => d - b'A' + 10,
    };
    Some(Ok(digits
        .chunks_exact(2)
        .map(|p| (nibble(p[0]) << 4) | nibble(p[1]))
        .collect()))
}

fn decode(robot: Robot, crc: CrcChoice, input: &str) -> anyhow::Result<()> {
    let raw = read_input(input)?;
    let bytes = match parse_hex(&raw) {
        Some(hex) => hex?,
        None => raw,
    };
    let opts = DecodeOptions {
        crc: match crc {
            CrcChoice::Plain => CrcAccept::Plain,
            CrcChoice::Scrambled => CrcAccept::Scrambled,
            CrcChoice::Either => CrcAccept::Either,
        },
    };
    let json = match detect(robot, bytes.len()) {
        Some(Kind::Cmd) => {
            let cmd = decode_cmd_with(robot, &bytes, &opts)
                .with_context(|| format!("invalid {robot} command"))?;
            serde_json::to_string_pretty(&cmd)?
        }
        Some(Kind::State) => {
            let state = decode_state_with(robot, &bytes, &opts)
                .with_context(|| format!("invalid {robot} state"))?;
            serde_json::to_string_pretty(&state)?
        }
        None => bail!(
            "wrong length: found {} bytes, expected {} ({robot} command) or {} ({robot} state)",
            bytes.len(),
            robot.cmd_len(),
            robot.state_len()
        ),
    };
    let mut out = std::io::stdout().lock();
    writeln!(out, "{json}").context("cannot write standard output")?;
    Ok(())
}

fn parse_json<T: serde::de::DeserializeOwned>(value: serde_json::Value) -> anyhow::Result<T> {
    serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        anyhow::anyhow!("at {path}: {}", e.into_inner())
    })
}

fn encode(robot: Robot, hex: bool, crc: CrcWrite, input: &str) -> anyhow::Result<()> {
    let text = if input.trim_start().starts_with('{') {
        input.as_bytes().to_vec()
    } else {
        read_input(input)?
    };
    let value: serde_json::Value = serde_json::from_slice(&text).context("input is not JSON")?;
    let is_cmd = value.get("motor_cmd").is_some();
    let is_state = value.get("motor_state").is_some();
    let opts = EncodeOptions { crc };
    let mut buf = [0u8; MAX_DATAGRAM_LEN];
    let (len, report): (usize, EncodeReport) = match (is_cmd, is_state) {
        (true, false) => {
            let cmd: LowCmd = parse_json(value).context("invalid command JSON")?;
            let r = encode_cmd_with(&cmd, robot, &mut buf, &opts)?;
            (robot.cmd_len(), r)
        }
        (false, true) => {
            let state: LowState = parse_json(value).context("invalid state JSON")?;
            let r = encode_state_with(&state, robot, &mut buf, &opts)?;
            (robot.state_len(), r)
        }
        (true, true) => bail!("input has both motor_cmd and motor_state, expected one of them"),
        (false, false) => bail!(
            "input has neither motor_cmd (command) nor motor_state (state), expected one of them"
        ),
    };
    for (motor, field, v) in report.iter() {
        eprintln!(
            "warning: limited motor {motor} {field}: requested {}, sent {}",
            v.requested, v.sent
        );
    }
    let mut out = std::io::stdout().lock();
    if hex {
        let mut line = String::with_capacity(2 * len + 1);
        for b in &buf[..len] {
            line.push_str(&format!("{b:02x}"));
        }
        writeln!(out, "{line}")
    } else {
        out.write_all(&buf[..len])
    }
    .context("cannot write standard output")?;
    out.flush().context("cannot write standard output")?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::parse_hex;

    #[test]
    fn hex_text_is_recognised_and_binary_is_not() {
        let parsed = parse_hex(b"fe ef\nff0A\n").map(|r| r.ok());
        assert_eq!(parsed, Some(Some(vec![0xFE, 0xEF, 0xFF, 0x0A])));
        assert!(parse_hex(&[0xFF, 0x00, 0x01]).is_none());
        assert!(parse_hex(b"").is_none());
        assert!(matches!(parse_hex(b"abc"), Some(Err(_))));
    }
}
