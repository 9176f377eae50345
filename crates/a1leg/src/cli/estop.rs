//! `a1leg estop`: stops the robot now, over the daemon's e-stop socket (a datagram beside the
//! status socket, which nothing another client does can delay; see
//! [`a1legd_api::estop`]). A daemon without that socket (an older one) gets the e-stop over
//! its status socket instead.

use a1legd_api::estop::{self, EstopError};
use a1legd_api::status::{self, ClientError, DEFAULT_SOCKET, Request, Response};
use anyhow::{Context, bail};
use std::path::{Path, PathBuf};

/// Arguments of `a1leg estop`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Why: logged by the daemon with who sent it, and recorded.
    #[arg(value_name = "REASON", default_value = "")]
    pub reason: String,
    /// Status socket of the daemon; its e-stop socket is `estop.sock` in the same directory.
    #[arg(long, value_name = "STATUS_SOCKET_PATH", default_value = DEFAULT_SOCKET)]
    pub socket: PathBuf,
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    let sent = send(&args.socket, &args.reason)?;
    println!("e-stop accepted by the daemon on {}", sent.socket.display());
    Ok(())
}

/// An e-stop the daemon accepted.
#[derive(Clone, Debug, PartialEq)]
pub struct Sent {
    /// The socket it went over: the e-stop socket, or the status socket of an older daemon.
    pub socket: PathBuf,
    pub response: Response,
}

/// Sends an operator e-stop to the daemon serving `status_socket`, over the e-stop socket
/// beside it; over the status socket only when there is no e-stop socket (an older daemon).
/// An error unless the daemon accepted it.
pub fn send(status_socket: &Path, reason: &str) -> anyhow::Result<Sent> {
    let estop_socket = estop::socket_beside(status_socket);
    let (socket, response) = match estop::send(&estop_socket, reason) {
        Ok(answer) => (estop_socket, answer.response),
        Err(EstopError::Missing { .. }) => {
            let request = Request::Estop {
                reason: reason.to_string(),
            };
            match status::request(status_socket, &request) {
                Ok(response) => (status_socket.to_path_buf(), response),
                Err(ClientError::NotRunning { source, .. }) => bail!(
                    "the daemon is not running: there is no e-stop socket {} and nothing is \
                     serving the status socket {} ({source})",
                    estop_socket.display(),
                    status_socket.display()
                ),
                Err(e) => {
                    return Err(e).with_context(|| {
                        format!(
                            "there is no e-stop socket {}, and the e-stop over the status socket \
                             failed",
                            estop_socket.display()
                        )
                    });
                }
            }
        }
        Err(e) => return Err(e.into()),
    };
    if !response.ok {
        bail!(
            "the daemon on {} refused the e-stop: {}",
            socket.display(),
            response.error.as_deref().unwrap_or("no reason given")
        );
    }
    Ok(Sent { socket, response })
}
