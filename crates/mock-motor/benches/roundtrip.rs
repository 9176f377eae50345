//! Lockstep round trip over loopback against the `mock-motor` binary in another process,
//! next to a bare UDP ping-pong of the same datagram sizes (610 bytes out, 771 back) against
//! an echo process (this bench executable re-run in echo mode), in the same run.
//!
//! Besides criterion's two estimates it prints the ratio of the two, measured in interleaved
//! batches so that drift of the machine's load affects both alike.
//!
//! Both servers run on one CPU and the client on another (when there are two): where the
//! scheduler would otherwise put a woken peer (next to the client or across) changes a round
//! trip by a factor of two, and it need not choose alike for the two peers.

use std::io::{BufRead, BufReader};
use std::net::{SocketAddr, UdpSocket};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use a1_proto::{A1_LOWCMD_LEN, A1_LOWSTATE_LEN, LowCmd, MAX_DATAGRAM_LEN, MotorCmd, Robot};
use criterion::Criterion;

/// Set in the environment of the echo child: the address to bind.
const ECHO_ENV: &str = "MOCK_MOTOR_BENCH_ECHO";
const MOCK_MOTOR: &str = env!("CARGO_BIN_EXE_mock-motor");

/// The echo process: answers every datagram with 771 bytes.
fn run_echo(listen: &str) {
    let socket = match UdpSocket::bind(listen) {
        Ok(s) => s,
        Err(e) => panic!("echo: cannot bind {listen}: {e}"),
    };
    match socket.local_addr() {
        Ok(addr) => eprintln!("echo: serving on {addr}"),
        Err(e) => panic!("echo: {e}"),
    }
    let reply = [0u8; A1_LOWSTATE_LEN];
    let mut buf = [0u8; 2048];
    loop {
        if let Ok((_, from)) = socket.recv_from(&mut buf) {
            let _ = socket.send_to(&reply, from);
        }
    }
}

/// A child that reports "... on ADDR" as its first stderr line.
struct Peer {
    child: Child,
    addr: SocketAddr,
}

impl Peer {
    fn start(mut command: Command) -> Peer {
        let mut child = match command.stderr(Stdio::piped()).spawn() {
            Ok(c) => c,
            Err(e) => panic!("cannot start {command:?}: {e}"),
        };
        let mut stderr = BufReader::new(child.stderr.take().expect("piped stderr"));
        let mut line = String::new();
        let _ = stderr.read_line(&mut line);
        std::thread::spawn(move || std::io::copy(&mut stderr, &mut std::io::sink()));
        let addr = match line.trim().rsplit(" on ").next().map(str::parse) {
            Some(Ok(addr)) => addr,
            _ => panic!("no address in {line:?}"),
        };
        Peer { child, addr }
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

struct Client {
    socket: UdpSocket,
    command: [u8; A1_LOWCMD_LEN],
    buf: [u8; 2048],
}

impl Client {
    fn new() -> Client {
        let socket = UdpSocket::bind("127.0.0.1:0").expect("bind client");
        socket
            .set_read_timeout(Some(Duration::from_secs(2)))
            .expect("timeout");
        let mut cmd = LowCmd::init(Robot::A1);
        for j in 0..3 {
            cmd.motor_cmd[j] = MotorCmd::pd([0.0, 0.9, -1.6][j], 0.0, 40.0, 1.0, 0.0);
        }
        let mut bytes = [0u8; MAX_DATAGRAM_LEN];
        a1_proto::encode_cmd(&cmd, Robot::A1, &mut bytes).expect("encode");
        let mut command = [0u8; A1_LOWCMD_LEN];
        command.copy_from_slice(&bytes[..A1_LOWCMD_LEN]);
        Client {
            socket,
            command,
            buf: [0; 2048],
        }
    }

    /// One command out, one 771-byte answer back.
    fn round_trip(&mut self, to: SocketAddr) {
        self.socket.send_to(&self.command, to).expect("send");
        match self.socket.recv_from(&mut self.buf) {
            Ok((A1_LOWSTATE_LEN, _)) => {}
            Ok((n, _)) => panic!("answer of {n} bytes"),
            Err(e) => panic!("no answer from {to}: {e}"),
        }
    }
}

/// Restricts the calling thread (and what it spawns from now on) to one CPU; false if that is
/// not possible here.
fn pin_to_cpu(cpu: usize) -> bool {
    // SAFETY: cpu_set_t is plain data; CPU_SET writes within it (cpu < CPU_SETSIZE checked);
    // sched_setaffinity only reads it.
    unsafe {
        if cpu >= libc::CPU_SETSIZE as usize {
            return false;
        }
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
    }
}

fn main() {
    if let Ok(listen) = std::env::var(ECHO_ENV) {
        run_echo(&listen);
        return;
    }
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let pinned = cpus >= 2 && pin_to_cpu(1);
    let exe = std::env::current_exe().expect("current exe");
    let mut echo = Command::new(exe);
    echo.env(ECHO_ENV, "127.0.0.1:0");
    let echo = Peer::start(echo);
    let mut mock = Command::new(MOCK_MOTOR);
    mock.args([
        "--listen",
        "127.0.0.1:0",
        "--clock",
        "lockstep",
        "--robot",
        "a1",
    ]);
    let mock = Peer::start(mock);
    // The servers inherited CPU 1; the client moves to CPU 0.
    let pinned = pinned && pin_to_cpu(0);
    println!(
        "placement: {}",
        if pinned {
            "servers on CPU 1, client on CPU 0"
        } else {
            "left to the scheduler (fewer than two CPUs usable)"
        }
    );
    let mut client = Client::new();
    // Warm both peers up.
    for _ in 0..2000 {
        client.round_trip(echo.addr);
        client.round_trip(mock.addr);
    }

    let mut c = Criterion::default().configure_from_args();
    let mut group = c.benchmark_group("lockstep_roundtrip");
    group.bench_function("bare_udp_ping_pong_610_771", |b| {
        b.iter(|| client.round_trip(echo.addr))
    });
    group.bench_function("mock_motor_lockstep", |b| {
        b.iter(|| client.round_trip(mock.addr))
    });
    group.finish();

    // Where the server's time goes, without sockets: the codec and one plant period.
    let mut work = c.benchmark_group("server_work_no_socket");
    let mut plant = leg_plant::Plant::new(
        &leg_plant::Truth::a1_2022(),
        leg_plant::Leg::FR,
        leg_plant::Vec3::new(0.0, 0.8, -1.5),
        1,
    )
    .expect("plant");
    let state = a1_proto::LowState::default_for(Robot::A1);
    let mut out = [0u8; MAX_DATAGRAM_LEN];
    let command_bytes = client.command;
    work.bench_function("decode_cmd", |b| {
        // Results kept with std's black_box (criterion's re-reads them byte by byte).
        b.iter(|| {
            let _ = std::hint::black_box(a1_proto::decode_cmd(
                Robot::A1,
                std::hint::black_box(&command_bytes),
            ));
        })
    });
    work.bench_function("plant_step_1ms", |b| {
        let cmd = [leg_plant::MotorCommand::servo(0.9, 0.0, 40.0, 1.0, 0.0); 3];
        b.iter(|| plant.step(std::hint::black_box(&cmd), 1e-3))
    });
    work.bench_function("encode_state", |b| {
        b.iter(|| {
            let _ = std::hint::black_box(a1_proto::encode_state(
                std::hint::black_box(&state),
                Robot::A1,
                &mut out,
            ));
        })
    });
    work.finish();

    // Interleaved batches: median of the per-batch means.
    let batch = 500;
    let (mut bare, mut emulated) = (Vec::new(), Vec::new());
    for _ in 0..40 {
        for (peer, out) in [(echo.addr, &mut bare), (mock.addr, &mut emulated)] {
            let start = Instant::now();
            for _ in 0..batch {
                client.round_trip(peer);
            }
            out.push(start.elapsed().as_secs_f64() / batch as f64);
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (b, m) = (median(&mut bare), median(&mut emulated));
    println!(
        "interleaved medians: bare ping-pong {:.1} us, mock-motor lockstep {:.1} us, ratio {:.3} (goal <= 1.3)",
        b * 1e6,
        m * 1e6,
        m / b
    );
    c.final_summary();
}
