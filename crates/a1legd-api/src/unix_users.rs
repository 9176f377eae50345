//! Look-ups in the user database (users and groups), for the re-arm group of the config
//! and for the status client's explanation of who may use the socket.

use std::ffi::{CStr, CString};

/// The id of the group called `name`; `None` if there is no such group.
pub fn group_id(name: &CStr) -> std::io::Result<Option<u32>> {
    // SAFETY: `group` is plain old data (integers and pointers); all-zero is a valid value,
    // and getgrnam_r fills it; every pointer is valid for the call.
    lookup(|group: &mut libc::group, buf, found| unsafe {
        libc::getgrnam_r(name.as_ptr(), group, buf.as_mut_ptr(), buf.len(), found)
    })
    .map(|g| g.map(|g| g.gr_gid))
}

/// The name of group `gid`; `None` if the database has no such group.
pub fn group_name(gid: u32) -> std::io::Result<Option<String>> {
    let mut name = None;
    // SAFETY: as in `group_id`; gr_name points into `buf`, read before the next call.
    lookup(|group: &mut libc::group, buf, found| {
        let rc = unsafe { libc::getgrgid_r(gid, group, buf.as_mut_ptr(), buf.len(), found) };
        if rc == 0 && !found.is_null() {
            name = Some(
                unsafe { CStr::from_ptr(group.gr_name) }
                    .to_string_lossy()
                    .into_owned(),
            );
        }
        rc
    })?;
    Ok(name)
}

/// The login name of user `uid`; `None` if the database has no such user.
pub fn user_name(uid: u32) -> std::io::Result<Option<String>> {
    Ok(login_of(uid)?.map(|(name, _)| name.to_string_lossy().into_owned()))
}

/// The login name and login group of user `uid`; `None` if the database has no such user.
pub fn login_of(uid: u32) -> std::io::Result<Option<(CString, u32)>> {
    let mut login = None;
    // SAFETY: `passwd` is plain old data, filled by getpwuid_r; pw_name points into `buf`
    // and is copied before the buffer changes.
    lookup(|pw: &mut libc::passwd, buf, found| {
        let rc = unsafe { libc::getpwuid_r(uid, pw, buf.as_mut_ptr(), buf.len(), found) };
        if rc == 0 && !found.is_null() {
            login = Some((unsafe { CStr::from_ptr(pw.pw_name) }.to_owned(), pw.pw_gid));
        }
        rc
    })?;
    Ok(login)
}

/// Runs a reentrant `get*_r` call with a buffer that grows until the record fits; the
/// record when found.
fn lookup<T>(
    mut call: impl FnMut(&mut T, &mut [libc::c_char], &mut *mut T) -> libc::c_int,
) -> std::io::Result<Option<T>> {
    // A group with many members needs more than the first buffer.
    let mut buf: Vec<libc::c_char> = vec![0; 1024];
    loop {
        // SAFETY: the record types passed here (group, passwd) are plain old data for which
        // all-zero is a valid value.
        let mut record: T = unsafe { std::mem::zeroed() };
        let mut found: *mut T = std::ptr::null_mut();
        match call(&mut record, &mut buf, &mut found) {
            0 if found.is_null() => return Ok(None),
            0 => return Ok(Some(record)),
            libc::ERANGE if buf.len() < 1 << 20 => buf.resize(buf.len() * 2, 0),
            // Some NSS back ends report "not found" as an error.
            libc::ENOENT | libc::ESRCH => return Ok(None),
            e => return Err(std::io::Error::from_raw_os_error(e)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn root_resolves_both_ways_and_missing_names_do_not() {
        // Group and user 0 are "root" on Linux; looked up rather than assumed.
        assert_eq!(group_id(c"root").unwrap(), Some(0));
        assert_eq!(group_id(c"no-such-group-a1legd-test").unwrap(), None);
        assert_eq!(group_name(0).unwrap().as_deref(), Some("root"));
        assert_eq!(user_name(0).unwrap().as_deref(), Some("root"));
        assert_eq!(group_name(3_999_999_999).unwrap(), None);
        assert_eq!(user_name(3_999_999_999).unwrap(), None);
    }
}
