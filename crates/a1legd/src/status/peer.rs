//! Who is on the other end of a status connection, and whether they may re-arm.
//!
//! The kernel records the connecting process's uid, gid and pid when it connects
//! (SO_PEERCRED); a client cannot choose them. Reading the status and an e-stop are open to
//! everyone who can connect (the socket's mode 0660 already limits that to the daemon's user
//! and group): stopping the leg must never wait on a permission. A re-arm moves the leg
//! again, so it is kept to the daemon's own user, root, and members of `status.rearm_group`.

use a1legd_api::config::UnixGroup;
use std::fmt;
use std::os::fd::AsRawFd;
use std::os::unix::net::UnixStream;

/// The credentials of the process that connected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Peer {
    pub uid: u32,
    /// Its primary (effective) group at connect time.
    pub gid: u32,
    pub pid: i32,
}

impl fmt::Display for Peer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "uid {} gid {} pid {}", self.uid, self.gid, self.pid)
    }
}

impl Peer {
    /// This process, as a peer would see it (tests, logs).
    pub fn this_process() -> Peer {
        // SAFETY: these calls cannot fail and touch no memory.
        unsafe {
            Peer {
                uid: libc::geteuid(),
                gid: libc::getegid(),
                pid: libc::getpid(),
            }
        }
    }
}

/// The credentials the kernel recorded when the peer of `stream` connected.
pub fn peer_credentials(stream: &UnixStream) -> std::io::Result<Peer> {
    let mut cred = libc::ucred {
        pid: 0,
        uid: 0,
        gid: 0,
    };
    let mut len = std::mem::size_of::<libc::ucred>() as libc::socklen_t;
    // SAFETY: `cred` is a writable ucred and `len` its size, as SO_PEERCRED expects; the
    // descriptor is owned by `stream` for the duration of the call.
    let rc = unsafe {
        libc::getsockopt(
            stream.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_PEERCRED,
            (&raw mut cred).cast(),
            &mut len,
        )
    };
    if rc != 0 {
        return Err(std::io::Error::last_os_error());
    }
    if len as usize != std::mem::size_of::<libc::ucred>() {
        return Err(std::io::Error::other(format!(
            "SO_PEERCRED returned {len} bytes, expected {}",
            std::mem::size_of::<libc::ucred>()
        )));
    }
    Ok(Peer {
        uid: cred.uid,
        gid: cred.gid,
        pid: cred.pid,
    })
}

/// The groups the user database lists for `uid` (its login group and its supplementary
/// groups); `None` if `uid` has no user entry.
pub fn user_groups(uid: u32) -> std::io::Result<Option<Vec<u32>>> {
    let Some((name, login_gid)) = a1legd_api::unix_users::login_of(uid)? else {
        return Ok(None);
    };
    let mut groups: Vec<libc::gid_t> = vec![0; 32];
    loop {
        let mut count = libc::c_int::try_from(groups.len()).unwrap_or(libc::c_int::MAX);
        // SAFETY: `name` is NUL-terminated; `groups` holds `count` entries, and getgrouplist
        // writes at most that many (it reports the number needed when they do not fit).
        let rc = unsafe {
            libc::getgrouplist(name.as_ptr(), login_gid, groups.as_mut_ptr(), &mut count)
        };
        let needed = usize::try_from(count).unwrap_or(0);
        if rc >= 0 {
            groups.truncate(needed.min(groups.len()));
            return Ok(Some(groups));
        }
        if groups.len() >= 1 << 16 {
            return Err(std::io::Error::other(format!(
                "user {name:?} is in more than {} groups",
                groups.len()
            )));
        }
        let larger = needed.max(groups.len() * 2);
        groups.resize(larger, 0);
    }
}

/// Who may re-arm besides anyone: the daemon's user, root and the configured group.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RearmPolicy {
    /// The daemon's effective uid (the socket's owner).
    pub daemon_uid: u32,
    /// `status.rearm_group`, resolved.
    pub group: Option<UnixGroup>,
}

/// Why a re-arm is allowed (logged with the command).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RearmGrant {
    DaemonUser,
    Root,
    /// The peer's primary gid (from SO_PEERCRED) is the re-arm group.
    PrimaryGroup,
    /// The user database lists the peer's user in the re-arm group.
    GroupMember,
}

impl RearmGrant {
    pub fn as_str(self) -> &'static str {
        match self {
            RearmGrant::DaemonUser => "daemon user",
            RearmGrant::Root => "root",
            RearmGrant::PrimaryGroup => "primary group is status.rearm_group",
            RearmGrant::GroupMember => "member of status.rearm_group",
        }
    }
}

/// A refused re-arm: who asked and who may.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("re-arm refused: uid {uid} is not {allowed}{note}")]
pub struct RearmRefused {
    pub uid: u32,
    /// Who may, in words.
    allowed: String,
    /// Why the group check could not be completed, if it could not.
    note: String,
}

impl RearmPolicy {
    /// The policy for this process: its effective uid is the daemon's user.
    pub fn for_this_process(group: Option<UnixGroup>) -> RearmPolicy {
        RearmPolicy {
            daemon_uid: Peer::this_process().uid,
            group,
        }
    }

    /// Decides whether `peer` may re-arm. `groups_of(uid)` returns the groups the user
    /// database lists for a uid (`None`: no user entry); it is asked only when the uid and
    /// the primary gid do not already decide.
    pub fn authorize(
        &self,
        peer: &Peer,
        groups_of: impl FnOnce(u32) -> std::io::Result<Option<Vec<u32>>>,
    ) -> Result<RearmGrant, RearmRefused> {
        if peer.uid == self.daemon_uid {
            return Ok(RearmGrant::DaemonUser);
        }
        if peer.uid == 0 {
            return Ok(RearmGrant::Root);
        }
        let Some(group) = &self.group else {
            return Err(RearmRefused {
                uid: peer.uid,
                allowed: format!(
                    "the daemon's user (uid {}) or root, and status.rearm_group is not set",
                    self.daemon_uid
                ),
                note: String::new(),
            });
        };
        if peer.gid == group.gid {
            return Ok(RearmGrant::PrimaryGroup);
        }
        let note = match groups_of(peer.uid) {
            Ok(Some(groups)) if groups.contains(&group.gid) => {
                return Ok(RearmGrant::GroupMember);
            }
            Ok(Some(_)) => String::new(),
            Ok(None) => " (it has no user entry, so only its primary gid counted)".to_string(),
            Err(e) => format!(" (its groups could not be read: {e})"),
        };
        Err(RearmRefused {
            uid: peer.uid,
            allowed: format!(
                "the daemon's user (uid {}), root, or a member of group {} (gid {})",
                self.daemon_uid, group.name, group.gid
            ),
            note,
        })
    }
}
