//! A rate-limited wire: `--link-rate [HOST=]RATE` and `--link-burst BYTES` on namespaced hosts.

use crate::common::{both, etcnet_output};

#[test]
fn bad_wire_flags_are_refused_naming_the_flag() {
    let rt = ["run", "--clock", "realtime", "--no-baseline", "--set", "steps=10"];
    for (args, flag) in [
        (&["--link-rate", "0kbit"][..], "--link-rate"),
        (&["--link-rate", "fast"][..], "--link-rate"),
        (&["--link-rate", "sensor=1mbit"][..], "--link-rate"),
        (&["--link-rate", "1mbit"][..], "--link-rate needs --hosts netns"),
        (&["--link-burst", "5000"][..], "--link-burst needs --link-rate"),
    ] {
        let out = etcnet_output(&[&rt[..], args].concat());
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", both(&out));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(flag), "{args:?}: {err}");
    }
}

#[cfg(feature = "zenoh")]
#[test]
fn a_rate_limited_host_sends_no_faster_than_its_rate_and_its_bucket_goes_with_its_namespace() {
    use crate::common::{etcnet, namespaces_of, namespaces_or_skip, tmp};
    if !namespaces_or_skip("a_rate_limited_host") {
        return;
    }
    let burst = 2 * 3028u64;
    let bad = etcnet_output(&[
        "run",
        "--transport",
        "zenoh",
        "--hosts",
        "netns",
        "--link-rate",
        "1mbit",
        "--link-burst",
        "100",
    ]);
    assert_eq!(bad.status.code(), Some(2), "{}", both(&bad));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--link-burst must be in"), "{}", both(&bad));
    // The observer's host held to 100 kbit/s, well below what its events take at 2 ms (about
    // 480 kbit/s): its bucket makes packets wait and refuses some; the others' at 50 mbit/s.
    let summary = tmp("limited.json");
    let started = std::time::Instant::now();
    let child = etcnet()
        .args(["run", "--transport", "zenoh", "--hosts", "netns", "--clock", "realtime", "--period-ms", "2"])
        .args([
            "--set",
            "steps=500",
            "--no-baseline",
            "--link-rate",
            "50mbit",
            "--link-rate",
            "observer=100kbit",
        ])
        .args(["--link-burst", &burst.to_string(), "--summary"])
        .arg(&summary)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id();
    // A run whose observer cannot send its events may fail (the controller misses them, the
    // loop may diverge): what is tested is the wire, which the summary has either way.
    let out = child.wait_with_output().unwrap();
    let elapsed = started.elapsed().as_secs_f64();
    assert!(namespaces_of(pid).is_empty(), "namespaces left: {:?}", namespaces_of(pid));
    let j: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).unwrap())
        .unwrap_or_else(|e| panic!("{e}: {}", both(&out)));
    let hosts = j["hosts"].as_array().unwrap_or_else(|| panic!("no hosts: {}", both(&out)));
    for h in hosts {
        let b = &h["bucket"];
        let rate = if h["node"] == "observer" { 100_000 } else { 50_000_000 };
        assert_eq!(b["rate_bits_per_s"].as_u64(), Some(rate), "{h}");
        // The kernel keeps the burst in its clock's ticks: read back within 1 %.
        assert!(b["burst_bytes"].as_u64().unwrap().abs_diff(burst) <= burst / 100, "{h}");
    }
    let observer = &hosts[1];
    let tx = observer["tx_bytes"].as_u64().unwrap();
    // What left the host's interface in the run, within the rate over the whole command's time
    // (an upper bound of the run's) and one burst.
    assert!(
        tx as f64 <= 100_000.0 / 8.0 * elapsed + burst as f64,
        "{tx} bytes in {elapsed:.1} s: {observer}"
    );
    assert!(observer["bucket"]["overlimits"].as_u64().unwrap() > 0, "packets waited: {observer}");
}
