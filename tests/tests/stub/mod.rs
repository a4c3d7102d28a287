//! Where the `firmware_stub` binary is, for tests that run the emulated hardware as a process.

use std::path::PathBuf;

/// `target/<profile>/firmware_stub`, beside this test's executable (`target/<profile>/deps/NAME-HASH`).
/// `cargo test` does not build another package's binary; `scripts/test.sh` builds it first.
pub fn binary() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let bin = exe
        .parent()
        .and_then(|deps| deps.parent())
        .map(|profile| profile.join("firmware_stub"))
        .expect("test executable lies in target/<profile>/deps");
    assert!(
        bin.exists(),
        "{} not found: build it first with `cargo build -p firmware_stub` (same profile and \
         target dir as the tests; scripts/test.sh does this)",
        bin.display()
    );
    bin
}
