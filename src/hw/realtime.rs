//! Real-time scheduling for the threads that answer the KRCs.
//!
//! A KRC grades an answer that misses its cycle as missed and falls back to monitor mode at two
//! in ten (`hw::fri::krc`, notes/fri-lwr4.md): the thread that answers must be woken within the
//! cycle whatever else the machine does (the recorder's writer, the camera's detection). Linux
//! gives that to a `SCHED_FIFO` thread; an ordinary one waits behind every other runnable
//! thread. Raising needs the permission (root, `CAP_SYS_NICE`, or an `rtprio` limit in
//! /etc/security/limits.conf): without it the thread stays at normal priority and the caller
//! says so.

/// The control loop's `SCHED_FIFO` priority; the puller's thread runs one above it (its work is
/// a few microseconds and its KRC is not in phase with the cutter's).
pub const CONTROL_PRIORITY: i32 = 80;

/// Puts the calling thread under `SCHED_FIFO` at `priority` (1-99).
pub fn raise_current_thread(priority: i32) -> Result<(), String> {
    if !(1..=99).contains(&priority) {
        return Err(format!("SCHED_FIFO priority {priority} is outside 1-99"));
    }
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: sched_setscheduler reads `param` (a valid, initialised struct that outlives the
    // call); pid 0 is the calling thread.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error().to_string())
    }
}

/// The calling thread's scheduling policy and priority, e.g. `("SCHED_FIFO", 80)`.
pub fn current_thread() -> (&'static str, i32) {
    // SAFETY: both calls only read the calling thread's scheduling state; `param` is a valid,
    // initialised struct the kernel writes into.
    let (policy, prio) = unsafe {
        let mut param = libc::sched_param { sched_priority: 0 };
        let policy = libc::sched_getscheduler(0);
        libc::sched_getparam(0, &mut param);
        (policy, param.sched_priority)
    };
    let name = match policy {
        libc::SCHED_FIFO => "SCHED_FIFO",
        libc::SCHED_RR => "SCHED_RR",
        libc::SCHED_OTHER => "SCHED_OTHER",
        _ => "other",
    };
    (name, prio)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_priority_outside_the_fifo_range_is_refused_before_the_kernel_is_asked() {
        assert!(raise_current_thread(0).is_err());
        assert!(raise_current_thread(100).is_err());
    }

    /// In a thread of its own (the test harness's threads are left alone): either the raise
    /// took and the kernel reports SCHED_FIFO at that priority, or it was refused and the
    /// thread is still where it was.
    #[test]
    fn a_raise_is_what_the_kernel_then_reports() {
        let seen = std::thread::spawn(|| {
            let before = current_thread();
            let r = raise_current_thread(10);
            (before, r, current_thread())
        })
        .join()
        .expect("thread");
        match seen {
            (_, Ok(()), after) => assert_eq!(after, ("SCHED_FIFO", 10)),
            (before, Err(_), after) => assert_eq!(before, after),
        }
    }
}
