//! Helpers of the vcan test suite (see `tests/vcan/run`).

/// SO_RCVBUF on a socket (the kernel doubles it and caps it at rmem_max).
pub fn set_recv_buffer(fd: i32, bytes: i32) -> std::io::Result<()> {
    // SAFETY: setsockopt with a valid fd and a pointer to an i32 of the stated size.
    let rc = unsafe { libc::setsockopt(fd, libc::SOL_SOCKET, libc::SO_RCVBUF, (&bytes as *const i32).cast(), std::mem::size_of::<i32>() as libc::socklen_t) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}
