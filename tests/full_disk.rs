//! A recording into a small tmpfs that fills: the flight finishes, the piece the full disk
//! closed replays bit for bit up to its last message, `fly` names the file and the span it lost
//! and exits 3, nothing panics, and once space is freed the recording resumes in a new piece
//! that replays too. The tmpfs is mounted in a private mount namespace (`unshare -rm`): outside
//! CI a machine that refuses one skips with a message; under `CI=true` that is a failure.

mod common;
use common::{run, skyhaul, text};

/// Runs `script` with `sh` in a new user and mount namespace; `None` where that is refused.
fn in_mount_namespace(script: &str) -> Option<std::process::Output> {
    let probe = std::process::Command::new("unshare")
        .args(["-rm", "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt"])
        .output();
    match probe {
        Ok(o) if o.status.success() => {}
        other => {
            let why = match other {
                Ok(o) => String::from_utf8_lossy(&o.stderr).into_owned(),
                Err(e) => e.to_string(),
            };
            assert!(
                std::env::var("CI").as_deref() != Ok("true"),
                "a private tmpfs (unshare -rm, mount -t tmpfs) is refused here: {why}"
            );
            eprintln!("skipped: a private tmpfs is refused here (unshare -rm): {why}");
            return None;
        }
    }
    Some(
        std::process::Command::new("unshare")
            .args(["-rm", "sh", "-c", script])
            .output()
            .expect("unshare runs"),
    )
}

#[test]
fn a_full_disk_closes_the_piece_and_the_recording_resumes_when_space_returns() {
    let out = std::env::temp_dir().join(format!("skyhaul-full-disk-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    std::fs::create_dir_all(&out).unwrap();
    let disk = out.join("disk");
    std::fs::create_dir_all(&disk).unwrap();
    // 3 MB of tmpfs with 2.6 MB taken: the recording (about 0.25 MB per 10 s episode) fills
    // the rest within two episodes; the filler goes once `fly` says the recording stopped.
    let script = format!(
        r#"set -u
D='{disk}'; O='{out}'
mount -t tmpfs -o size=3m tmpfs "$D" || exit 90
head -c 2600000 /dev/zero > "$D/filler" 2>/dev/null
'{bin}' fly --no-zenoh --controller pid --episodes 8 --duration 10 --seed 5 --realtime 16 \
  --json --record "$D/run.mcap" > "$O/fly.out" 2> "$O/fly.err" &
pid=$!
n=0
while ! grep -q 'closed at' "$O/fly.err" && kill -0 $pid 2>/dev/null && [ $n -lt 600 ]; do
  sleep 0.05; n=$((n+1))
done
rm -f "$D/filler"
wait $pid; echo $? > "$O/fly.rc"
cp "$D"/*.mcap "$O"/
"#,
        disk = disk.display(),
        out = out.display(),
        bin = env!("CARGO_BIN_EXE_skyhaul"),
    );
    let Some(ran) = in_mount_namespace(&script) else {
        return;
    };
    assert!(ran.status.success(), "{}", text(&ran));
    let err = std::fs::read_to_string(out.join("fly.err")).unwrap();
    let rc = std::fs::read_to_string(out.join("fly.rc")).unwrap();
    assert_eq!(rc.trim(), "3", "fly should exit 3 naming the loss:\n{err}");
    assert!(!err.contains("panicked"), "{err}");
    let closed = out.join("run.mcap");
    let resumed = out.join("run-001.mcap");
    // The message names the file, why, and the span lost, and where recording went on.
    let loss = err
        .lines()
        .find(|l| l.starts_with("error: recording"))
        .unwrap_or_else(|| panic!("no loss named:\n{err}"));
    assert!(
        loss.contains("run.mcap closed at")
            && loss.contains("No space left on device")
            && loss.contains("lost ")
            && loss.contains("resumed in")
            && loss.contains("run-001.mcap"),
        "{loss}"
    );
    // All 8 episodes were flown.
    let flown = std::fs::read_to_string(out.join("fly.out")).unwrap();
    assert_eq!(flown.lines().count(), 8, "{flown}");

    // The closed piece: complete up to its last message, and it says why it stopped.
    let inspect = run(&["inspect", closed.to_str().unwrap()]);
    assert!(inspect.status.success(), "{}", text(&inspect));
    assert!(
        text(&inspect).contains("stopped early: No space left on device"),
        "{}",
        text(&inspect)
    );
    for piece in [&closed, &resumed] {
        let replay = run(&["replay", "--verify", piece.to_str().unwrap()]);
        assert!(
            replay.status.success() && text(&replay).contains("bit for bit"),
            "{}: {}",
            piece.display(),
            text(&replay)
        );
    }
    // Together: they join across the lost span, which is named.
    let both = run(&[
        "replay",
        "--verify",
        closed.to_str().unwrap(),
        resumed.to_str().unwrap(),
    ]);
    assert!(both.status.success(), "{}", text(&both));
    assert!(
        text(&both).contains("resumes the recording after a loss"),
        "{}",
        text(&both)
    );
    // The resumed piece goes on to the last episode.
    let json = skyhaul()
        .args(["inspect", "--json", resumed.to_str().unwrap()])
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&json.stdout).unwrap();
    let last = v["episodes"].as_array().unwrap().last().unwrap();
    assert_eq!(last["episode"], 7, "{v}");
    let _ = std::fs::remove_dir_all(&out);
}
