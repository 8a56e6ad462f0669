//! `sandcell run`: the cell config loaded, the process set started, the batch run or resumed,
//! the report at the end.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use sandcell_ipc::Domain;
use sandcell_ipc::msg::JobState as State;
use sandcell_ipc::runtime::{create_node, install_shutdown_flag};

use crate::cell::Cell;
use crate::claim::Claim;
use crate::config::{Backend, CellConfig, CellDigest, Clock, DeviceSettings};
use crate::journal::{Journal, report};
use crate::process::{ProcessManager, ProcessSpec};
use crate::report::{Event, Reporter};

/// How `sandcell run` was asked to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The cell config file.
    pub config: PathBuf,
    /// Override the config's clock with realtime.
    pub realtime: bool,
    /// Start a new batch even if the journal holds an unfinished one.
    pub new_batch: bool,
    /// Pause before the first step (commissioning: check or swap devices, then resume).
    pub paused: bool,
    /// Report the batch as JSON lines (one object per event) instead of text.
    pub json: bool,
    /// Do not record the batch (the config's `[record]` notwithstanding).
    pub no_record: bool,
    /// The `sandcell` executable the builtin services run from.
    pub exe: PathBuf,
}

/// Runs a batch: starts the processes, resumes or begins the batch, and ends with the report.
pub fn run(options: &RunOptions) -> anyhow::Result<()> {
    let mut config = CellConfig::load(&options.config)?;
    if options.realtime {
        config.clock = Clock::Realtime;
    }
    config.set_recording(!options.no_record);
    let domain = config.domain()?;
    let state_dir = config.state_dir();
    std::fs::create_dir_all(&state_dir).map_err(|e| {
        anyhow::anyhow!("cannot create the state folder {}: {e}", state_dir.display())
    })?;
    let state_dir = std::fs::canonicalize(&state_dir).unwrap_or(state_dir);
    // Before anything of the cell is touched (its log, its journal, its services, its devices):
    // this supervisor alone runs the cell, until it ends.
    let _claim = Claim::take(&domain, &state_dir, &options.config)?;
    check_devices_free(&config)?;
    // The console shows the job's progress; the supervisor's log goes next to the services'.
    let log = state_dir.join("logs").join("supervisor.log");
    sandcell_ipc::runtime::init_logging_to_file("supervisor", &log)
        .map_err(|e| anyhow::anyhow!("cannot open the supervisor's log {}: {e}", log.display()))?;
    let (journal, progress) = Journal::open(&state_dir.join("journal.jsonl"))?;
    let digest = config.digest(&options.config)?;
    let resumed = progress.unfinished() && !options.new_batch;
    if resumed {
        check_unchanged(&progress, &digest, &state_dir)?;
    }
    let shutdown = install_shutdown_flag()?;
    ignore_hangup()?;
    let specs = process_specs(&config, &domain, &options.exe, &state_dir)?;
    let mut reporter = Reporter::stdout(options.json);
    reporter.emit(Event::CellStarted {
        domain: domain.name().to_owned(),
        services: specs.len(),
        clock: config.clock.name().to_owned(),
        objects: config.batch.objects,
        logs: state_dir.join("logs").display().to_string(),
    });
    let manager = ProcessManager::start(&domain, specs)?;
    let node = create_node("supervisor", &domain)?;
    let mut cell =
        Cell::new(&config, &options.config, &node, manager, journal, shutdown, reporter)?;
    if options.paused {
        cell.pause_before_first_step();
    }
    let outcome = cell.run_batch(if resumed { Some(progress.records) } else { None }, digest);
    let (records, mut reporter) = cell.shut_down();
    reporter.emit(Event::Report { objects: report(&records) });
    let journal = state_dir.join("journal.jsonl").display().to_string();
    match outcome {
        Ok(State::BatchDone) => {
            reporter.emit(Event::BatchEnded {
                state: State::BatchDone.name().to_owned(),
                done: true,
                journal,
            });
            Ok(())
        }
        Ok(state) => {
            reporter.emit(Event::BatchEnded {
                state: state.name().to_owned(),
                done: false,
                journal: journal.clone(),
            });
            anyhow::bail!(
                "the batch ended in state {}: run again to resume it (journal {journal})",
                state.name(),
            )
        }
        Err(e) => Err(e),
    }
}

/// Refuses to resume a batch in a cell that changed since the batch began: the journal's
/// faces and objects would be taken for those of another object or another set-up.
fn check_unchanged(
    progress: &crate::journal::Progress,
    now: &CellDigest,
    state_dir: &Path,
) -> anyhow::Result<()> {
    let Some(began) = progress.digest() else {
        tracing::warn!(
            "the journal's batch does not say which cell it was begun in: resumed as is"
        );
        return Ok(());
    };
    let changes = began.changes(now);
    if !changes.is_empty() {
        anyhow::bail!(
            "the cell changed since its unfinished batch began (journal {}): {}; `sandcell run \
             --new-batch` starts over, or undo the change to resume the batch",
            state_dir.join("journal.jsonl").display(),
            changes.join("; ")
        );
    }
    Ok(())
}

/// A batch outlives its terminal: a hangup (an SSH session dropped, a terminal window closed)
/// is not a stop, and the job goes on with its log (the console's lines are lost, which the
/// reporter notes once). SIGINT and SIGTERM still stop it cleanly. The services, started after
/// this, ignore it too.
fn ignore_hangup() -> anyhow::Result<()> {
    // SAFETY: setting a signal's disposition to SIG_IGN installs no handler code.
    if unsafe { libc::signal(libc::SIGHUP, libc::SIG_IGN) } == libc::SIG_ERR {
        anyhow::bail!("cannot ignore SIGHUP: {}", std::io::Error::last_os_error());
    }
    Ok(())
}

/// Refuses a device of the cell that another process drives already (the OS tells for a
/// Net F/T: a UDP socket connected to its address), before any service starts.
fn check_devices_free(config: &CellConfig) -> anyhow::Result<()> {
    for (device, device_config) in config.devices.all() {
        if device_config.backend != Backend::Netft {
            continue;
        }
        let key = format!("devices.{device}.netft");
        let settings = config
            .device_settings(device, device_config, Backend::Netft)
            .map_err(|message| anyhow::anyhow!("{key}: {message}"))?;
        if let DeviceSettings::Netft(text) = settings {
            let netft = sandcell_netft::NetFtConfig::parse(&text, &key)?;
            sandcell_netft::service::check_sensor_free(&netft)
                .map_err(|e| anyhow::anyhow!("devices.{device}: {e}"))?;
        }
    }
    Ok(())
}

/// The process set of a checked cell config: one spec per service. The simulator serves the
/// devices whose backend is `sim`; each hardware driver gets its device's settings (the
/// EtherCAT and Net F/T drivers as a config file written to `<state-dir>/devices/`).
fn process_specs(
    config: &CellConfig,
    domain: &Domain,
    exe: &Path,
    state_dir: &Path,
) -> anyhow::Result<Vec<ProcessSpec>> {
    let mut driver_args: BTreeMap<&str, Vec<String>> = BTreeMap::new();
    let mut simulated = vec!["robot"];
    // The Modbus driver serves the I/O module and the converter in one process: one file.
    let mut modbus = toml::Table::new();
    for (device, device_config) in config.devices.all() {
        if device_config.backend == Backend::Sim && device != "robot" {
            simulated.push(device);
        }
        let configured = [
            (Backend::Ethercat, device_config.ethercat.is_some()),
            (Backend::Netft, device_config.netft.is_some()),
            (Backend::Files, device_config.files.is_some()),
            (Backend::Ros2, device_config.ros2.is_some()),
            // Only the devices on Modbus now: the driver serves every device of its file.
            (Backend::Modbus, false),
        ];
        for (backend, given) in configured {
            if !(given || device_config.backend == backend) {
                continue;
            }
            let settings =
                config.device_settings(device, device_config, backend).map_err(|message| {
                    anyhow::anyhow!("devices.{device}.{}: {message}", backend.name())
                })?;
            match settings {
                DeviceSettings::Sim => {}
                DeviceSettings::Ethercat(text)
                | DeviceSettings::Netft(text)
                | DeviceSettings::Ros2(text) => {
                    let driver = backend.driver();
                    let dir = state_dir.join("devices");
                    let file = dir.join(format!("{device}-{driver}.toml"));
                    std::fs::create_dir_all(&dir)
                        .and_then(|()| std::fs::write(&file, text))
                        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", file.display()))?;
                    driver_args.insert(driver, vec!["--config".into(), file.display().to_string()]);
                }
                DeviceSettings::Files(folder) => {
                    driver_args.insert(
                        "scanner-files",
                        vec!["--folder".into(), folder.display().to_string()],
                    );
                }
                DeviceSettings::Modbus(text) => {
                    let table: toml::Table = toml::from_str(&text)?;
                    modbus.insert(device.to_owned(), toml::Value::Table(table));
                }
            }
        }
    }
    if !modbus.is_empty() {
        let dir = state_dir.join("devices");
        let file = dir.join("modbus.toml");
        std::fs::create_dir_all(&dir)
            .and_then(|()| std::fs::write(&file, toml::to_string(&modbus).unwrap_or_default()))
            .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", file.display()))?;
        driver_args.insert("modbus", vec!["--config".into(), file.display().to_string()]);
    }
    driver_args.insert("sim", vec!["--serve".into(), simulated.join(",")]);
    // The gateway publishes the journal's records as they are written.
    let journal = state_dir.join("journal.jsonl").display().to_string();
    driver_args.insert("gateway", vec!["--journal".into(), journal.clone()]);
    // The recorder: the batch's samples into the state folder.
    let record = &config.record;
    let mut recorder = vec![
        "--folder".to_owned(),
        state_dir.join(&record.folder).display().to_string(),
        "--journal".to_owned(),
        journal,
        "--keep-gb".to_owned(),
        record.keep_gb.to_string(),
        "--file-mb".to_owned(),
        record.file_mb.to_string(),
        "--reserve-mb".to_owned(),
        record.reserve_mb.to_string(),
        "--compression".to_owned(),
        record.compression.clone(),
    ];
    for service in &record.services {
        recorder.extend(["--service".to_owned(), service.clone()]);
    }
    driver_args.insert("recorder", recorder);
    let logs = config.state_dir().join("logs");
    let mut env = vec![(sandcell_ipc::domain::DOMAIN_ENV.to_owned(), domain.name().to_owned())];
    if let Some(root) = domain.root() {
        env.push((sandcell_ipc::domain::IPC_ROOT_ENV.to_owned(), root.display().to_string()));
    }
    Ok(config
        .services
        .iter()
        .map(|(name, service)| {
            let (program, mut args) = match (&service.builtin, &service.command) {
                (Some(builtin), _) => {
                    let mut args = vec!["service".to_owned(), builtin.clone()];
                    if matches!(builtin.as_str(), "sim" | "controller" | "ethercat") {
                        args.extend(["--clock".to_owned(), config.clock.name().to_owned()]);
                    }
                    args.extend(driver_args.get(builtin.as_str()).into_iter().flatten().cloned());
                    if builtin == "sim"
                        && let Some(object) = &config.batch.object_file
                    {
                        args.extend([
                            "--object".to_owned(),
                            config.resolve(object).display().to_string(),
                        ]);
                    }
                    (exe.to_owned(), args)
                }
                (None, Some(command)) => {
                    let program = if command.components().count() > 1 {
                        config.resolve(command)
                    } else {
                        command.clone()
                    };
                    (program, Vec::new())
                }
                (None, None) => unreachable!("checked by CellConfig::check"),
            };
            if let Some(file) = &service.config {
                args.extend(["--config".to_owned(), config.resolve(file).display().to_string()]);
            }
            args.extend(service.args.iter().cloned());
            let mut env = env.clone();
            env.extend(service.env.iter().map(|(k, v)| (k.clone(), v.clone())));
            ProcessSpec {
                name: name.clone(),
                program,
                args,
                env,
                log: logs.join(format!("{name}.log")),
                // A driver whose device another backend serves waits for a swap.
                standby: standby_driver(config, service),
                settings: service.clone(),
            }
        })
        .collect())
}

/// True for a hardware driver whose device is served by another backend now.
fn standby_driver(config: &CellConfig, service: &crate::config::ServiceConfig) -> bool {
    match service.role() {
        Some("ethercat") => config.devices.robot.backend != Backend::Ethercat,
        Some("netft") => config.devices.sensor.backend != Backend::Netft,
        Some("scanner-files") => config.devices.scanner.backend != Backend::Files,
        Some("scanner-ros2") => config.devices.scanner.backend != Backend::Ros2,
        Some("modbus") => {
            config.devices.io.backend != Backend::Modbus
                && config.devices.belt.backend != Backend::Modbus
        }
        _ => false,
    }
}
