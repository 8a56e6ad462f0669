//! `sandcell ethercat scan --interface IF`: the SubDevices of a segment, for commissioning
//! (position, station address, alias, identity, name, AL state and status code), as the
//! EtherLab master's `ethercat slaves` lists them. The scan takes them to PRE-OP.

use clap::Args;

use super::bus::{self, Found};
use super::config::EthercatConfig;

/// Arguments of `sandcell ethercat scan`.
#[derive(Debug, Args, Clone)]
pub struct ScanArgs {
    /// The network interface of the segment.
    #[arg(long)]
    pub interface: String,
    /// One JSON object per SubDevice instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// The table of what a scan found.
pub fn table(found: &[Found]) -> String {
    let mut out = String::from(
        "pos  addr    alias  vendor      product     revision    serial      state    AL status  name\n",
    );
    for f in found {
        let id = f.identity;
        out.push_str(&format!(
            "{:<4} {:#06x}  {:<5}  {:#010x}  {:#010x}  {:#010x}  {:<10}  {:<7}  {:#06x}     {}\n",
            f.position,
            f.address,
            f.alias,
            id.vendor,
            id.product,
            id.revision,
            id.serial,
            f.state,
            f.al_status,
            f.name
        ));
    }
    out
}

/// The JSON line of one SubDevice.
pub fn json(f: &Found) -> String {
    let id = f.identity;
    format!(
        "{{\"position\":{},\"address\":{},\"alias\":{},\"vendor\":{},\"product\":{},\"revision\":{},\"serial\":{},\"name\":{:?},\"state\":{:?},\"al_status\":{}}}",
        f.position,
        f.address,
        f.alias,
        id.vendor,
        id.product,
        id.revision,
        id.serial,
        f.name,
        f.state,
        f.al_status
    )
}

/// Runs the scan and prints what it found.
pub fn run(args: ScanArgs) -> anyhow::Result<()> {
    let config = EthercatConfig {
        interface: args.interface.clone(),
        distributed_clocks: false,
        ..EthercatConfig::default()
    };
    let found = bus::scan(&config)?;
    if args.json {
        for f in &found {
            println!("{}", json(f));
        }
    } else {
        print!("{}", table(&found));
    }
    Ok(())
}
