//! One large cloud through shared memory, checked byte for byte.

use core::time::Duration;

use anyhow::Context;
use clap::Args;
use sandcell_ipc::msg::{CloudHeader, CloudPurpose, Point};
use sandcell_ipc::services::SCANNER_CLOUD;
use serde_json::json;

use crate::common::{emit, start};

/// Arguments of `probe cloud-send`.
#[derive(Debug, Args)]
pub struct CloudSendArgs {
    /// Points in the cloud.
    #[arg(long, default_value_t = 2_000_000)]
    points: usize,
    /// After sending, keep the cloud published until stdin closes (so its shared memory can be
    /// inspected while receivers hold it).
    #[arg(long)]
    hold_until_stdin_closes: bool,
}

/// Arguments of `probe cloud-recv`.
#[derive(Debug, Args)]
pub struct CloudRecvArgs {
    /// Give up after this long, ms.
    #[arg(long, default_value_t = 30_000)]
    timeout_ms: u64,
}

/// FNV-1a, 64 bit, over bytes.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |hash, &b| {
        (hash ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// The bytes of a slice of points.
fn point_bytes(points: &[Point]) -> &[u8] {
    // SAFETY: `Point` is `repr(C)` of four `f32` without padding, so every byte is initialised;
    // the byte slice covers exactly the memory of `points`.
    unsafe {
        core::slice::from_raw_parts(points.as_ptr().cast::<u8>(), core::mem::size_of_val(points))
    }
}

/// A deterministic, varied point for index `i`.
fn point(i: usize) -> Point {
    let mut z = (i as u64).wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^= z >> 31;
    Point {
        x: (z & 0xffff) as f32 * 1e-5,
        y: ((z >> 16) & 0xffff) as f32 * 1e-5,
        z: ((z >> 32) & 0xffff) as f32 * 1e-5,
        intensity: ((z >> 48) & 0xff) as f32 / 255.0,
    }
}

/// Resident memory of this process from `/proc/self/status`, KiB: (private anonymous, shared
/// memory).
fn resident_kib() -> (u64, u64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find_map(|line| line.strip_prefix(name))
            .and_then(|rest| rest.split_whitespace().next())
            .and_then(|kib| kib.parse().ok())
            .unwrap_or(0)
    };
    (field("RssAnon:"), field("RssShmem:"))
}

pub(crate) fn send(args: CloudSendArgs) -> anyhow::Result<()> {
    let rt = start("probe-cloud-send")?;
    let mut sender = SCANNER_CLOUD.sender(&rt.node)?;
    let header = CloudHeader {
        cloud_id: 1,
        view_count: 1,
        purpose: CloudPurpose::Model.code(),
        face_id: -1,
        ..Default::default()
    };
    let mut loan = sender.loan(args.points).context("loaning the cloud")?;
    for (i, slot) in loan.elements_mut().iter_mut().enumerate() {
        slot.write(point(i));
    }
    // The checksum is computed over the bytes as they lie in shared memory.
    // SAFETY: every element was written by the loop above.
    let written = unsafe {
        core::slice::from_raw_parts(loan.elements_mut().as_ptr().cast::<Point>(), args.points)
    };
    let checksum = fnv1a(point_bytes(written));
    // SAFETY: every element was written by the loop above.
    unsafe { loan.send_assume_init(header) }.context("sending the cloud")?;
    let (anon_kib, shmem_kib) = resident_kib();
    emit(&json!({
        "points": args.points,
        "bytes": args.points * core::mem::size_of::<Point>(),
        "checksum": format!("{checksum:016x}"),
        "rss_anon_kib": anon_kib,
        "rss_shmem_kib": shmem_kib,
    }))?;
    if args.hold_until_stdin_closes {
        let mut sink = Vec::new();
        std::io::Read::read_to_end(&mut std::io::stdin(), &mut sink)?;
    }
    Ok(())
}

pub(crate) fn recv(args: CloudRecvArgs) -> anyhow::Result<()> {
    let rt = start("probe-cloud-recv")?;
    let receiver = SCANNER_CLOUD.receiver(&rt.node, 1)?;
    emit(&json!({ "ready": true }))?;
    let deadline = std::time::Instant::now() + Duration::from_millis(args.timeout_ms);
    loop {
        if let Some(sample) = receiver.receive()? {
            let checksum = fnv1a(point_bytes(sample.payload()));
            return emit(&json!({
                "points": sample.payload().len(),
                "cloud_id": sample.user_header().cloud_id,
                "seq": sample.user_header().stamp.seq,
                "checksum": format!("{checksum:016x}"),
            }));
        }
        let now = std::time::Instant::now();
        anyhow::ensure!(
            now < deadline && !rt.shutdown_requested(),
            "no cloud on {} within {} ms",
            SCANNER_CLOUD.name,
            args.timeout_ms
        );
        receiver.wait((deadline - now).min(Duration::from_millis(100)))?;
    }
}
