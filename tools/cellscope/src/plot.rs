//! `plot`: the paper's Fig. 11 for any run: contact force against its setpoint, the impedance
//! error z_q, the control input u and the joint positions over cell time, from a recording or
//! a few seconds of the live cell, to PNG or SVG.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use plotters::coord::Shift;
use plotters::prelude::*;
use sandcell_ipc::Domain;
use sandcell_ipc::msg::{ControllerStatus, JointState, Wire};
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::{CONTROLLER_STATUS, JOINT_STATE};

/// The traces of one run.
#[derive(Debug, Default)]
pub struct Traces {
    /// Controller status records, in order.
    pub status: Vec<ControllerStatus>,
    /// Joint states, in order.
    pub joints: Vec<JointState>,
}

/// Reads the traces of a recording (its raw channels).
pub fn read(file: &Path) -> anyhow::Result<Traces> {
    let bytes = std::fs::read(file).with_context(|| format!("cannot read {}", file.display()))?;
    let recovered = crate::recording::read(file, &bytes)?;
    crate::recording::say_recovered(file, &recovered);
    let mut traces = Traces::default();
    for message in &recovered.messages {
        if message.channel.message_encoding != crate::recording::RAW_ENCODING {
            continue;
        }
        let service = message.channel.metadata.get("sandcell.service").map(String::as_str);
        if service == Some(CONTROLLER_STATUS.name) {
            traces.status.extend(ControllerStatus::from_bytes(&message.data));
        } else if service == Some(JOINT_STATE.name) {
            traces.joints.extend(JointState::from_bytes(&message.data));
        }
    }
    Ok(traces)
}

/// `plot --from FILE.mcap -o OUT`.
pub fn from_file(file: &Path, output: &Path) -> anyhow::Result<()> {
    let traces = read(file)?;
    if traces.status.is_empty() && traces.joints.is_empty() {
        anyhow::bail!(
            "{} holds neither {} nor {}: record them (`cellscope record -o FILE {} {}`)",
            file.display(),
            CONTROLLER_STATUS.name,
            JOINT_STATE.name,
            CONTROLLER_STATUS.name,
            JOINT_STATE.name
        );
    }
    draw(&traces, output)
}

/// `plot --live-s S -o OUT`: S seconds of the running cell.
pub fn live(
    domain: &Domain,
    span: Duration,
    output: &Path,
    stop: &Arc<AtomicBool>,
) -> anyhow::Result<()> {
    let node = create_node(&format!("cellscope-plot-{}", std::process::id()), domain)?;
    let status = CONTROLLER_STATUS.receiver(&node, 1024)?;
    let joints = JOINT_STATE.receiver(&node, 1024)?;
    let mut traces = Traces::default();
    let end = Instant::now() + span;
    while Instant::now() < end && !stop.load(Ordering::Relaxed) {
        status.wait(Duration::from_millis(5))?;
        while let Some(s) = status.receive()? {
            traces.status.push(*s.payload());
        }
        while let Some(j) = joints.receive()? {
            traces.joints.push(*j.payload());
        }
    }
    if traces.status.is_empty() && traces.joints.is_empty() {
        anyhow::bail!(
            "no controller status or joint state in domain {:?}: is the cell running?",
            domain.name()
        );
    }
    draw(&traces, output)
}

static FONT: &[u8] = include_bytes!("../fonts/DejaVuSansMono.ttf");

/// Draws the four panels to `output` (.png or .svg).
pub fn draw(traces: &Traces, output: &Path) -> anyhow::Result<()> {
    let size = (1200, 1400);
    // Text is laid out with the embedded font, so a plot looks the same on every machine.
    plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
        .map_err(|_| anyhow::anyhow!("the embedded font is not a TrueType font"))?;
    match output.extension().and_then(|e| e.to_str()) {
        Some("svg") => panels(&SVGBackend::new(output, size).into_drawing_area(), traces)?,
        Some("png") => panels(&BitMapBackend::new(output, size).into_drawing_area(), traces)?,
        _ => anyhow::bail!("{}: give a .png or .svg file", output.display()),
    }
    Ok(())
}

type Series = Vec<(String, Vec<(f64, f64)>)>;

fn panels<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, traces: &Traces) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let fail = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("drawing the plot: {e:?}");
    root.fill(&WHITE).map_err(fail)?;
    let t0 = traces
        .status
        .first()
        .map(|s| s.stamp.cell_time_ns)
        .into_iter()
        .chain(traces.joints.first().map(|j| j.stamp.cell_time_ns))
        .min()
        .unwrap_or(0);
    let t = |ns: u64| ns.saturating_sub(t0) as f64 * 1e-9;
    let per_joint = |pick: &dyn Fn(&ControllerStatus) -> [f64; 4]| -> Series {
        (0..4)
            .map(|k| {
                (
                    ["x", "y", "θ1", "θ2"][k].to_owned(),
                    traces.status.iter().map(|s| (t(s.stamp.cell_time_ns), pick(s)[k])).collect(),
                )
            })
            .collect()
    };
    let force: Series = vec![
        (
            "contact force".into(),
            traces.status.iter().map(|s| (t(s.stamp.cell_time_ns), s.contact_force_n)).collect(),
        ),
        (
            "setpoint".into(),
            traces.status.iter().map(|s| (t(s.stamp.cell_time_ns), s.force_setpoint_n)).collect(),
        ),
    ];
    let joints: Series = (0..4)
        .map(|k| {
            (
                ["x [m]", "y [m]", "θ1 [rad]", "θ2 [rad]"][k].to_owned(),
                traces.joints.iter().map(|j| (t(j.stamp.cell_time_ns), j.q[k])).collect(),
            )
        })
        .collect();
    let areas = root.split_evenly((4, 1));
    let charts = [
        ("(a) contact force [N]", force),
        ("(b) impedance error z_q", per_joint(&|s| s.z_q)),
        ("(c) control input u [N, N·m]", per_joint(&|s| s.u)),
        ("(d) joint positions", joints),
    ];
    for (area, (title, series)) in areas.iter().zip(charts) {
        chart(area, title, &series)?;
    }
    root.present().map_err(fail)?;
    Ok(())
}

fn chart<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    series: &Series,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let fail = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("drawing {title}: {e:?}");
    let points =
        series.iter().flat_map(|(_, s)| s.iter()).filter(|(x, y)| x.is_finite() && y.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in points {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !x0.is_finite() {
        (x0, x1, y0, y1) = (0.0, 1.0, -1.0, 1.0);
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    let pad = ((y1 - y0) * 0.05).max(1e-9);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
        .map_err(fail)?;
    chart
        .configure_mesh()
        .x_desc("cell time [s]")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(fail)?;
    for (i, (name, data)) in series.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        chart
            .draw_series(LineSeries::new(data.iter().copied(), color.stroke_width(2)))
            .map_err(fail)?
            .label(name.as_str())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 14))
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(fail)?;
    Ok(())
}
