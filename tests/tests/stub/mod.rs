//! Where the workspace's binaries are, for tests that run the emulated hardware or the harvester as a
//! process.

use std::path::PathBuf;

/// The workspace binary `name` (`firmware_stub`, `harvester`), beside this test's executable
/// (`target/<profile>/deps/NAME-HASH`). `cargo test` does not build another package's binary;
/// `scripts/test.sh` builds both first.
pub fn built(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let bin = exe
        .parent()
        .and_then(|deps| deps.parent())
        .map(|profile| profile.join(name))
        .expect("test executable lies in target/<profile>/deps");
    assert!(
        bin.exists(),
        "{} not found: build it first with `cargo build --release -p firmware_stub -p control` \
         (same profile and target dir as the tests; scripts/test.sh does this)",
        bin.display()
    );
    bin
}
