//! `udp-flood`: floods one UDP address with foreign datagrams as fast as the loopback takes
//! them, from several threads, for a bounded time; prints one JSON line with what it sent.
//!
//! Sizes are drawn from `--min-size..=--max-size`; every `--state-every`-th datagram has
//! exactly the A1 LowState length (771 bytes), half of those a valid encoding (CRC and all),
//! so that only the source check can refuse them. The process and its threads run at nice 19
//! under `SCHED_IDLE`: on a small machine the flood must not take the CPU from the emulator or
//! the test, only the idle time.

use a1_proto::{LowState, Robot, encode_state};
use clap::Parser;
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

#[derive(Debug, Parser)]
#[command(
    name = "udp-flood",
    about = "Floods a UDP address with foreign datagrams at the loopback's full rate"
)]
struct Args {
    /// Where to send, e.g. 127.0.0.1:8080.
    #[arg(long)]
    target: SocketAddr,
    /// How long to flood, seconds.
    #[arg(long, default_value_t = 2.0)]
    duration: f64,
    /// Sending threads, each with a socket of its own.
    #[arg(long, default_value_t = 3)]
    threads: usize,
    /// Smallest datagram, bytes.
    #[arg(long, default_value_t = 1)]
    min_size: usize,
    /// Largest datagram, bytes.
    #[arg(long, default_value_t = 1400)]
    max_size: usize,
    /// Every this many datagrams one has the A1 LowState length (0: none).
    #[arg(long, default_value_t = 4)]
    state_every: u64,
    /// Seed of the sizes and contents.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

/// What one thread sent.
#[derive(Debug, Default, Clone, Copy)]
struct Sent {
    datagrams: u64,
    bytes: u64,
    state_sized: u64,
    valid_states: u64,
    errors: u64,
}

/// The largest datagram a UDP socket sends in one piece on loopback, with room to spare.
const MAX_SIZE: usize = 65_000;

/// Nice 19 and `SCHED_IDLE` for the calling thread (on Linux, `PRIO_PROCESS` with 0 is the
/// calling thread; threads spawned afterwards inherit both). Nice 19 alone is not enough with
/// more flood threads than CPUs: a woken emulator then waited for a flood thread's time slice
/// and answered late on about half the ticks; an idle-policy thread is preempted at once by
/// any other thread that wakes. Returns whether both were set.
fn renice_this_thread() -> bool {
    // SAFETY: plain system calls on the calling thread; the sched_param is valid.
    unsafe {
        let nice = libc::setpriority(libc::PRIO_PROCESS, 0, 19) == 0;
        let param = libc::sched_param { sched_priority: 0 };
        let idle = libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) == 0;
        nice && idle
    }
}

/// xorshift64*: deterministic, cheap, good enough for sizes and filler bytes.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
}

fn flood(args: &Args, index: usize, valid_state: &[u8], until: Instant) -> std::io::Result<Sent> {
    renice_this_thread();
    let socket = UdpSocket::bind(SocketAddr::new(
        if args.target.is_ipv4() {
            [127, 0, 0, 1].into()
        } else {
            std::net::Ipv6Addr::LOCALHOST.into()
        },
        0,
    ))?;
    let mut rng = Rng(args
        .seed
        .wrapping_add(index as u64 + 1)
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        | 1);
    let mut buf = vec![0u8; args.max_size.max(valid_state.len())];
    for b in buf.iter_mut() {
        *b = rng.next() as u8;
    }
    let span = (args.max_size - args.min_size + 1) as u64;
    let mut sent = Sent::default();
    let mut n: u64 = 0;
    loop {
        // The clock only every 256 datagrams: a send takes a microsecond or two.
        if n.is_multiple_of(256) && Instant::now() >= until {
            break;
        }
        n += 1;
        let r = rng.next();
        let state_sized = args.state_every != 0 && n.is_multiple_of(args.state_every);
        let datagram: &[u8] = if state_sized && (r >> 32) & 1 == 0 {
            sent.valid_states += 1;
            valid_state
        } else {
            let len = if state_sized {
                valid_state.len()
            } else {
                args.min_size + (r % span) as usize
            };
            // A few bytes changed per datagram: no two in a row are alike.
            buf[0] = r as u8;
            buf[len / 2] = (r >> 8) as u8;
            buf[len - 1] = (r >> 16) as u8;
            &buf[..len]
        };
        match socket.send_to(datagram, args.target) {
            Ok(k) if k == datagram.len() => {
                sent.datagrams += 1;
                sent.bytes += k as u64;
                sent.state_sized += u64::from(state_sized);
            }
            _ => sent.errors += 1,
        }
    }
    Ok(sent)
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    anyhow::ensure!(
        (1..=MAX_SIZE).contains(&args.min_size) && args.min_size <= args.max_size,
        "sizes: 1 <= --min-size <= --max-size required"
    );
    anyhow::ensure!(args.max_size <= MAX_SIZE, "--max-size at most {MAX_SIZE}");
    anyhow::ensure!(
        args.duration.is_finite() && (0.0..=600.0).contains(&args.duration),
        "--duration in [0, 600] s"
    );
    anyhow::ensure!((1..=64).contains(&args.threads), "--threads in [1, 64]");
    let reniced = renice_this_thread();

    let robot = Robot::A1;
    let mut valid_state = vec![0u8; robot.state_len()];
    encode_state(&LowState::default_for(robot), robot, &mut valid_state)?;

    let started = Instant::now();
    let until = started + Duration::from_secs_f64(args.duration);
    let results: Vec<std::io::Result<Sent>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..args.threads)
            .map(|i| {
                let (args, valid_state) = (&args, &valid_state);
                s.spawn(move || flood(args, i, valid_state, until))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(std::io::Error::other("a flood thread panicked")))
            })
            .collect()
    });
    let seconds = started.elapsed().as_secs_f64();
    let mut total = Sent::default();
    for r in results {
        let t = r?;
        total.datagrams += t.datagrams;
        total.bytes += t.bytes;
        total.state_sized += t.state_sized;
        total.valid_states += t.valid_states;
        total.errors += t.errors;
    }
    let line = serde_json::json!({
        "target": args.target.to_string(),
        "threads": args.threads,
        "seconds": seconds,
        "sent": total.datagrams,
        "bytes": total.bytes,
        "state_sized": total.state_sized,
        "valid_states": total.valid_states,
        "send_errors": total.errors,
        "rate": total.datagrams as f64 / seconds.max(1e-9),
        "niced": reniced,
    });
    println!("{line}");
    Ok(())
}
