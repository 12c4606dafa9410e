//! Node processes started by hand: their memory does not grow with the steps (the rows stream to
//! `--out DIR/<node>.rows`), and they say at `info` what they are doing.

use std::path::Path;
use std::process::{Output, Stdio};

use crate::common::{etcnet, tmp_dir};
use proto::NodeId;
use proto::report::NodeReport;

/// The three nodes of run `id` started by hand (`RUST_LOG` unset: `info`), `args` added to each,
/// reports into `dir`; each one's output once all have ended.
fn by_hand(id: &str, args: &[&str], dir: &Path) -> Vec<(NodeId, Output)> {
    let children: Vec<_> = NodeId::ALL
        .iter()
        .map(|node| {
            let child = etcnet()
                .args(["node", node.name(), "--run-id", id, "--scenario", "paper_kmax", "--out"])
                .arg(dir)
                .args(args)
                .env_remove("RUST_LOG")
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap();
            (*node, child)
        })
        .collect();
    let outputs: Vec<_> = children.into_iter().map(|(n, c)| (n, c.wait_with_output().unwrap())).collect();
    for (node, out) in &outputs {
        assert!(out.status.success(), "{node}: {}\n{}", out.status, String::from_utf8_lossy(&out.stderr));
    }
    outputs
}

fn report(dir: &Path, node: NodeId) -> NodeReport {
    NodeReport::from_bytes(&std::fs::read(dir.join(format!("{}.report", node.name()))).unwrap()).unwrap()
}

/// Each node's private memory (`RssAnon`) at the end of a lock-step run of `steps` steps, in kB,
/// and the trace's records (joined from the row streams).
fn peaks(steps: u64) -> ([u64; 3], u64) {
    let dir = tmp_dir(&format!("peak{steps}"));
    let id = format!("m{}-{steps}", std::process::id());
    by_hand(&id, &["--set", &format!("steps={steps}")], &dir);
    let peaks = NodeId::ALL.map(|n| {
        let r = report(&dir, n);
        assert!(r.rows.is_empty() && r.round_ns.is_empty(), "{n}: the report holds no rows");
        assert!(r.peak_rss_kb > 0 && r.anon_rss_kb > 0, "{n}: the node says its memory");
        r.anon_rss_kb
    });
    let records = launch::stream::Streams::open(&dir).unwrap().count() as u64;
    std::fs::remove_dir_all(&dir).unwrap();
    (peaks, records)
}

#[test]
fn a_node_s_memory_does_not_grow_with_the_steps() {
    let (short, n) = peaks(2_000);
    assert_eq!(n, 2_000);
    let (long, n) = peaks(20_000);
    assert_eq!(n, 20_000, "the streams hold every step");
    // Kept in memory, the 18,000 more rows take 0.7 MB (plant: k, y, x and the round's time),
    // 1.3 MB (observer: k, yd, z1, event, xhat, |Theta|) and 0.8 MB (controller): measured so,
    // rows kept, as 4112 against 3388 kB, 4768 against 3512, 4188 against 3416. The peak
    // (`VmHWM`) counts the transport's shared memory too, which varies by 1 MB between runs.
    for ((node, s), l) in NodeId::ALL.iter().zip(short).zip(long) {
        assert!(l < s + 256, "{node}: {s} kB of private memory after 2000 steps, {l} kB after 20000");
    }
}

#[test]
fn nodes_started_by_hand_log_their_peers_progress_and_final_counts() {
    let dir = tmp_dir("log");
    let id = format!("l{}", std::process::id());
    let outputs = by_hand(&id, &["--set", "steps=300", "--progress-every", "100"], &dir);
    let log = |node: NodeId| {
        String::from_utf8_lossy(&outputs.iter().find(|(n, _)| *n == node).unwrap().1.stderr).into_owned()
    };
    let (plant, observer, controller) = (log(NodeId::Plant), log(NodeId::Observer), log(NodeId::Controller));
    assert!(plant.contains("plant node connected to observer and controller"), "{plant}");
    assert!(controller.contains("controller node connected to plant and observer"), "{controller}");
    for k in [100, 200, 300] {
        assert!(plant.contains(&format!("plant node: step {k} of 300; sent ")), "{plant}");
    }
    assert_eq!(plant.matches("plant node: step").count(), 3, "{plant}");
    assert!(plant.contains("frames on output; MSTE so far "), "{plant}");
    let events = report(&dir, NodeId::Observer).sent[&proto::Channel::Event].messages;
    assert!(
        observer.contains(&format!(
            "observer node ended after 300 steps of 300, {events} events; sent {events} frames ("
        )),
        "{observer}"
    );
    assert!(
        plant.contains("plant node ended after 300 steps of 300; MSTE ")
            && plant.contains("; received 300 frames ("),
        "{plant}"
    );
    assert!(
        controller.contains("on control; received ") && controller.contains(" on event, 300 frames ("),
        "{controller}"
    );

    // One step: singulars, and 0 turns progress off.
    let one = by_hand(&format!("{id}-1"), &["--set", "steps=1", "--progress-every", "0"], &dir);
    let observer = String::from_utf8_lossy(&one[1].1.stderr).into_owned();
    assert!(
        observer.contains("observer node ended after 1 step of 1, 1 event; sent 1 frame ("),
        "{observer}"
    );
    assert!(!observer.contains("observer node: step"), "{observer}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn without_out_a_node_keeps_and_writes_no_rows() {
    let dir = tmp_dir("none");
    let id = format!("n{}", std::process::id());
    let children: Vec<_> = NodeId::ALL
        .iter()
        .map(|node| {
            etcnet()
                .args(["node", node.name(), "--run-id", &id, "--scenario", "paper_kmax", "--set", "steps=50"])
                .current_dir(&dir)
                .env("RUST_LOG", "warn")
                .stderr(Stdio::null())
                .spawn()
                .unwrap()
        })
        .collect();
    for mut c in children {
        assert!(c.wait().unwrap().success());
    }
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0, "nothing written");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn out_and_record_dir_are_made_with_their_parents_and_a_file_in_the_way_is_exit_2() {
    let dir = tmp_dir("made");
    let (out, rec) = (dir.join("a/b/out"), dir.join("c/d/rec"));
    let id = format!("d{}", std::process::id());
    let rec_flag = rec.to_str().unwrap();
    by_hand(&id, &["--set", "steps=20", "--record-dir", rec_flag], &out);
    for node in NodeId::ALL {
        assert_eq!(report(&out, node).steps, 20, "{node}: its report in the directory it made");
        assert!(
            rec.join(format!("{}.rec", node.name())).is_file(),
            "{node}: its log in the directory it made"
        );
    }
    let file = dir.join("a/b/out/plant.report");
    for flag in ["--out", "--record-dir"] {
        let got = etcnet()
            .args(["node", "plant", "--run-id", &format!("{id}-x"), flag])
            .arg(&file)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&got.stderr);
        assert_eq!(got.status.code(), Some(2), "{flag} over a file: {stderr}");
        assert!(stderr.contains("is not a directory") && stderr.contains("plant.report"), "{flag}: {stderr}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
