//! SIGTERM through the one signal mechanism every process uses, in a
//! process of its own (the flag is sticky for the whole process).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use shm_schemas::signal::{install, terminated, termination_requested};

fn block_on(f: impl std::future::Future<Output = ()>) {
    struct Unpark(std::thread::Thread);
    impl std::task::Wake for Unpark {
        fn wake(self: std::sync::Arc<Self>) {
            self.0.unpark();
        }
    }
    let waker = std::task::Waker::from(std::sync::Arc::new(Unpark(std::thread::current())));
    let mut cx = std::task::Context::from_waker(&waker);
    let mut f = std::pin::pin!(f);
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while f.as_mut().poll(&mut cx).is_pending() {
        assert!(std::time::Instant::now() < deadline, "not woken");
        std::thread::park_timeout(std::time::Duration::from_secs(1));
    }
}

#[test]
fn a_sigterm_resolves_the_future_and_stays_requested() {
    install();
    let signaller = std::thread::spawn(|| {
        std::thread::sleep(std::time::Duration::from_millis(100));
        // SAFETY: raising a signal this process handles (install above).
        unsafe { libc::raise(libc::SIGTERM) };
    });
    block_on(terminated());
    signaller.join().expect("signaller");
    assert!(termination_requested());
    assert!(termination_requested(), "sticky");
    // A later wait resolves at once.
    block_on(terminated());
}
