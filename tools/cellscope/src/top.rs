//! `top`: a live dashboard of the cell: the job, every service (state, loop rate, missed ticks,
//! longest tick, restarts, heartbeat age, fault) and the 1 kHz streams (rate, latency, gaps).

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ratatui::Frame;
use ratatui::layout::{Constraint, Layout};
use ratatui::style::{Modifier, Style};
use ratatui::text::Line;
use ratatui::widgets::{Block, Paragraph, Row, Table};
use sandcell_ipc::Domain;
use sandcell_ipc::msg::{CellState, Heartbeat, Stamped};
use sandcell_ipc::runtime::{create_node, mono_now_ns};
use sandcell_ipc::services::{
    CELL_STATE, CONTROLLER_STATUS, HEARTBEAT, JOINT_COMMAND, JOINT_STATE, WRENCH,
};

use crate::hz::Rate;

/// What the dashboard shows, gathered between two frames.
#[derive(Default)]
struct View {
    cell: Option<CellState>,
    beats: BTreeMap<u32, (Heartbeat, Instant, f64)>,
    streams: BTreeMap<&'static str, Rate>,
}

/// `top`: `frames` text frames to stdout, or the interactive dashboard (q to quit).
pub fn run(
    domain: &Domain,
    refresh: Duration,
    frames: Option<u32>,
    stop: &Arc<AtomicBool>,
) -> anyhow::Result<()> {
    let node = create_node(&format!("cellscope-top-{}", std::process::id()), domain)?;
    let cells = CELL_STATE.receiver(&node, 4)?;
    let beats = HEARTBEAT.receiver(&node, 256)?;
    let joint_state = JOINT_STATE.receiver(&node, 1024)?;
    let joint_command = JOINT_COMMAND.receiver(&node, 1024)?;
    let wrench = WRENCH.receiver(&node, 1024)?;
    let status = CONTROLLER_STATUS.receiver(&node, 1024)?;
    let mut view = View::default();
    let gather = |view: &mut View, for_how_long: Duration| -> anyhow::Result<()> {
        let end = Instant::now() + for_how_long;
        for stream in view.streams.values_mut() {
            *stream = stream.next_window();
        }
        while Instant::now() < end {
            std::thread::sleep(Duration::from_millis(2));
            while let Some(s) = cells.receive()? {
                view.cell = Some(*s.payload());
            }
            while let Some(s) = beats.receive()? {
                let beat = *s.payload();
                let now = Instant::now();
                let rate = match view.beats.get(&beat.pid) {
                    Some((old, at, _)) if beat.ticks >= old.ticks => {
                        (beat.ticks - old.ticks) as f64
                            / now.duration_since(*at).as_secs_f64().max(1e-3)
                    }
                    Some((_, _, rate)) => *rate,
                    None => 0.0,
                };
                view.beats.insert(beat.pid, (beat, now, rate));
            }
            macro_rules! drain {
                ($rx:expr, $name:expr) => {
                    while let Some(s) = $rx.receive()? {
                        view.streams
                            .entry($name)
                            .or_default()
                            .add(s.payload().stamp(), mono_now_ns());
                    }
                };
            }
            drain!(joint_state, JOINT_STATE.name);
            drain!(joint_command, JOINT_COMMAND.name);
            drain!(wrench, WRENCH.name);
            drain!(status, CONTROLLER_STATUS.name);
        }
        // A process whose heartbeats stopped more than 5 s ago is gone from the table.
        view.beats.retain(|_, (_, at, _)| at.elapsed() < Duration::from_secs(5));
        Ok(())
    };

    show(
        |refresh| {
            gather(&mut view, refresh)?;
            Ok(screen(&view, domain))
        },
        refresh,
        frames,
        stop,
    )
}

/// One frame of the dashboard in words, from the local cell or from a gateway on the network.
#[derive(Debug, Default)]
pub(crate) struct Screen {
    /// The border's title.
    pub title: String,
    /// The job's lines.
    pub job: Vec<String>,
    /// Per service: name, pid, state, health, loop/s, missed, max tick, restarts, beat, fault.
    pub services: Vec<[String; 10]>,
    /// Per stream: name, rate, period, jitter, latency, max latency, gaps.
    pub streams: Vec<[String; 7]>,
}

/// Draws the frames `next` makes, one every `refresh`: `frames` of them to stdout as text, or
/// the interactive dashboard (q to quit).
pub(crate) fn show(
    mut next: impl FnMut(Duration) -> anyhow::Result<Screen>,
    refresh: Duration,
    frames: Option<u32>,
    stop: &Arc<AtomicBool>,
) -> anyhow::Result<()> {
    if let Some(frames) = frames {
        let backend = ratatui::backend::TestBackend::new(140, 40);
        let mut terminal = ratatui::Terminal::new(backend)?;
        for _ in 0..frames {
            let screen = next(refresh)?;
            terminal.draw(|f| draw(f, &screen))?;
            let buffer = terminal.backend().buffer().clone();
            let width = buffer.area.width as usize;
            let text: Vec<String> = buffer
                .content()
                .chunks(width)
                .map(|row| row.iter().map(|c| c.symbol()).collect::<String>().trim_end().to_owned())
                .collect();
            println!("{}\n", text.join("\n").trim_end());
        }
        return Ok(());
    }

    let mut terminal = ratatui::init();
    let result = (|| -> anyhow::Result<()> {
        use ratatui::crossterm::event::{self, Event, KeyCode, KeyModifiers};
        while !stop.load(Ordering::Relaxed) {
            let screen = next(refresh)?;
            terminal.draw(|f| draw(f, &screen))?;
            while event::poll(Duration::ZERO)? {
                if let Event::Key(key) = event::read()? {
                    let ctrl_c = key.code == KeyCode::Char('c')
                        && key.modifiers.contains(KeyModifiers::CONTROL);
                    if matches!(key.code, KeyCode::Char('q') | KeyCode::Esc) || ctrl_c {
                        return Ok(());
                    }
                }
            }
        }
        Ok(())
    })();
    ratatui::restore();
    result
}

/// The local view in words.
fn screen(view: &View, domain: &Domain) -> Screen {
    let job = match &view.cell {
        Some(cell) => vec![
            format!("job {}", cell.job_line()),
            format!(
                "fault: {}",
                Some(cell.fault.as_str()).filter(|f| !f.is_empty()).unwrap_or("none")
            ),
            cell.machine_lines().join("   "),
        ],
        None => vec!["no supervisor in this domain (no cell state)".to_owned()],
    };
    let restarts: BTreeMap<String, (u32, String)> = view
        .cell
        .iter()
        .flat_map(|c| c.services())
        .map(|s| {
            let health = s.health().map_or("?", |h| h.name());
            (s.name.as_str().to_owned(), (s.restarts, health.to_owned()))
        })
        .collect();
    let services = view
        .beats
        .values()
        .map(|(beat, at, rate)| {
            let name = beat.service.as_str().to_owned();
            let (restarts, health) = restarts.get(&name).cloned().unwrap_or((0, "-".into()));
            [
                name,
                beat.pid.to_string(),
                beat.state().map_or("?", |s| s.name()).to_owned(),
                health,
                format!("{rate:.0}"),
                beat.deadline_misses.to_string(),
                format!("{:.0} µs", beat.max_tick_ns as f64 * 1e-3),
                restarts.to_string(),
                format!("{} ms", at.elapsed().as_millis()),
                beat.fault.as_str().to_owned(),
            ]
        })
        .collect();
    let streams = view.streams.iter().map(|(name, rate)| stream_row(name, rate, true)).collect();
    Screen {
        title: format!(" cellscope top: domain {} (q quits) ", domain.name()),
        job,
        services,
        streams,
    }
}

/// A stream's row: its rate and periods, and with `latency` its latency and gaps.
pub(crate) fn stream_row(name: &str, rate: &Rate, latency: bool) -> [String; 7] {
    let v = rate.json(name);
    let f = |x: &serde_json::Value| x.as_f64().map_or("-".into(), |x| format!("{x:.3}"));
    let dash = || "-".to_owned();
    [
        name.to_owned(),
        format!("{:.1}", v["rate_hz"].as_f64().unwrap_or(0.0)),
        f(&v["period_ms"]["mean"]),
        f(&v["jitter_ms"]),
        if latency { f(&v["latency_ms"]["mean"]) } else { dash() },
        if latency { f(&v["latency_ms"]["max"]) } else { dash() },
        if latency { format!("{} ({} lost)", v["gaps"], v["lost"]) } else { dash() },
    ]
}

fn draw(frame: &mut Frame<'_>, screen: &Screen) {
    let [head, services, streams] =
        Layout::vertical([Constraint::Length(5), Constraint::Min(8), Constraint::Length(8)])
            .areas(frame.area());
    let job: Vec<Line<'_>> = screen.job.iter().map(|l| Line::from(l.as_str())).collect();
    frame.render_widget(
        Paragraph::new(job).block(Block::bordered().title(screen.title.as_str())),
        head,
    );
    let header = Row::new([
        "service", "pid", "state", "health", "loop/s", "missed", "max tick", "restarts", "beat",
        "fault",
    ])
    .style(Style::default().add_modifier(Modifier::BOLD));
    let rows: Vec<Row<'_>> = screen.services.iter().map(|r| Row::new(r.clone())).collect();
    let widths = [
        Constraint::Length(14),
        Constraint::Length(8),
        Constraint::Length(9),
        Constraint::Length(8),
        Constraint::Length(8),
        Constraint::Length(7),
        Constraint::Length(9),
        Constraint::Length(8),
        Constraint::Length(8),
        Constraint::Min(10),
    ];
    frame.render_widget(
        Table::new(rows, widths).header(header).block(Block::bordered().title(" services ")),
        services,
    );
    let header = Row::new([
        "stream",
        "rate Hz",
        "period ms",
        "jitter ms",
        "latency ms",
        "max latency",
        "gaps",
    ])
    .style(Style::default().add_modifier(Modifier::BOLD));
    let rows: Vec<Row<'_>> = screen.streams.iter().map(|r| Row::new(r.clone())).collect();
    let widths = [
        Constraint::Length(30),
        Constraint::Length(9),
        Constraint::Length(10),
        Constraint::Length(10),
        Constraint::Length(11),
        Constraint::Length(12),
        Constraint::Min(10),
    ];
    frame.render_widget(
        Table::new(rows, widths).header(header).block(Block::bordered().title(" 1 kHz streams ")),
        streams,
    );
}
