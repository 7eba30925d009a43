//! SIGINT / SIGTERM, seen the same way by every port and loop.
//!
//! iceoryx2 records a termination signal in a flag that each query also
//! clears, so two places asking would disagree. Every check in this crate
//! goes through [`termination_requested`], which makes the answer sticky:
//! once a termination signal was seen, it stays requested.

use std::sync::atomic::{AtomicBool, Ordering};

static REQUESTED: AtomicBool = AtomicBool::new(false);

/// Whether SIGINT or SIGTERM has arrived since the process started (needs
/// a [`crate::Transport`], whose node installs the handlers).
pub fn termination_requested() -> bool {
    if REQUESTED.load(Ordering::Relaxed) {
        return true;
    }
    if iceoryx2_bb_posix::signal::SignalHandler::termination_requested() {
        note_termination();
        return true;
    }
    false
}

/// Records that a termination signal arrived (seen by another query).
pub(crate) fn note_termination() {
    REQUESTED.store(true, Ordering::Relaxed);
}

/// Installs the SIGINT / SIGTERM handlers now, so a signal that arrives
/// before the first check is not lost. Every binary calls this at
/// start-up (the ports and [`termination_requested`] also install them).
/// It then releases the two signals if its starter held them
/// ([`hold_until_installed`]): one that came while the process was
/// starting is handled now, as a stop.
pub fn install() {
    // The first query creates iceoryx2's handler, which registers both.
    termination_requested();
    let set = stop_signals();
    // SAFETY: pthread_sigmask reads the set and changes only this
    // thread's mask.
    let rc =
        unsafe { libc::pthread_sigmask(libc::SIG_UNBLOCK, &raw const set, std::ptr::null_mut()) };
    if rc != 0 {
        tracing::error!(
            "cannot release SIGINT and SIGTERM: {}",
            std::io::Error::from_raw_os_error(rc)
        );
    }
}

/// SIGINT and SIGTERM, as a signal set.
fn stop_signals() -> libc::sigset_t {
    // SAFETY: sigemptyset initialises the set before sigaddset reads it;
    // both only write to it.
    unsafe {
        let mut set = std::mem::MaybeUninit::<libc::sigset_t>::uninit();
        libc::sigemptyset(set.as_mut_ptr());
        libc::sigaddset(set.as_mut_ptr(), libc::SIGINT);
        libc::sigaddset(set.as_mut_ptr(), libc::SIGTERM);
        set.assume_init()
    }
}

/// Starts `command`'s process with SIGINT and SIGTERM held (blocked), so
/// that a stop sent while it is still starting (loading libtorch, before
/// its `main` reaches [`install`]) waits for its handlers and stops it
/// cleanly instead of killing it by the default disposition. [`install`]
/// releases them. Only for this workspace's binaries, whose `main` calls
/// [`install`]: another program would keep them held.
pub fn hold_until_installed(command: &mut std::process::Command) -> &mut std::process::Command {
    use std::os::unix::process::CommandExt;
    let set = stop_signals();
    // SAFETY: the closure runs in the forked child before exec; it
    // allocates nothing and calls only sigprocmask, which is
    // async-signal-safe. The mask it sets survives exec.
    unsafe {
        command.pre_exec(move || {
            if libc::sigprocmask(libc::SIG_BLOCK, &raw const set, std::ptr::null_mut()) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        })
    }
}

/// How often [`terminated`]'s watcher looks at the flag.
const WATCH_PERIOD: std::time::Duration = std::time::Duration::from_millis(20);

/// Wakers of pending [`terminated`] futures; one watcher thread serves them
/// all and wakes each once, when the signal is seen.
static WAITERS: std::sync::Mutex<Vec<std::task::Waker>> = std::sync::Mutex::new(Vec::new());
static WATCHER: std::sync::Once = std::sync::Once::new();

/// Resolves once SIGINT or SIGTERM has arrived: the same signal, seen the
/// same way, for servers that stop through a future (tonic's
/// `serve_with_shutdown`). Runtime-agnostic: no tokio signal handler
/// competes with the one the ports use.
pub async fn terminated() {
    std::future::poll_fn(|cx| {
        if termination_requested() {
            return std::task::Poll::Ready(());
        }
        WAITERS
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .push(cx.waker().clone());
        WATCHER.call_once(|| {
            let spawned = std::thread::Builder::new()
                .name("termination-watch".into())
                .spawn(|| {
                    while !termination_requested() {
                        std::thread::sleep(WATCH_PERIOD);
                    }
                    let waiters = std::mem::take(
                        &mut *WAITERS
                            .lock()
                            .unwrap_or_else(std::sync::PoisonError::into_inner),
                    );
                    for waker in waiters {
                        waker.wake();
                    }
                });
            if let Err(e) = spawned {
                tracing::error!("cannot start the termination watcher: {e}");
            }
        });
        // The flag may have been set between the first check and the
        // push, after the watcher's last wake-up round.
        if termination_requested() {
            std::task::Poll::Ready(())
        } else {
            std::task::Poll::Pending
        }
    })
    .await;
}

/// Sends `sig` to `child` (a process this one started): how a supervisor
/// passes a stop on to the processes it runs.
pub fn send(child: &std::process::Child, sig: libc::c_int) {
    if let Ok(pid) = libc::pid_t::try_from(child.id()) {
        // SAFETY: kill(2) on our own child's pid touches no memory.
        unsafe {
            libc::kill(pid, sig);
        }
    }
}
