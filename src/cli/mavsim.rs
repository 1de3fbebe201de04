//! `touchdown mavsim`: recorded flights as live MAVLink aircraft (see `touchdown::tools::mavsim`).

use anyhow::{Result, bail};
use mavlink::MavlinkVersion;
use touchdown::core::geodesy::Origin;
use touchdown::formats::flight_log::read_flights;
use touchdown::tools::mavsim::{MavsimConfig, PositionMessage, run};

use super::args::{MavsimArgs, MavsimMessage};

pub fn execute(a: MavsimArgs) -> Result<()> {
    let message = match (a.message, a.origin.as_slice()) {
        (MavsimMessage::Local, _) => PositionMessage::LocalNed,
        (MavsimMessage::Global, [lat, lon, alt]) => {
            let o = Origin {
                lat: *lat,
                lon: *lon,
                alt: *alt,
            };
            let problems = o.problems();
            if !problems.is_empty() {
                bail!("--origin: {}", problems.join("; "));
            }
            PositionMessage::GlobalInt(o)
        }
        (MavsimMessage::Global, _) => bail!("--message global needs --origin LAT,LON,ALT"),
    };
    if !(a.speed >= 0.0 && a.speed.is_finite()) {
        bail!("--speed {} must be >= 0", a.speed);
    }
    let mut flights = Vec::new();
    for log in &a.logs {
        flights.extend(read_flights(log, &[])?.flights);
    }
    if !a.flights.is_empty() {
        for id in &a.flights {
            if !flights.iter().any(|f| &f.id == id) {
                bail!("no flight {id:?} in {:?}", a.logs);
            }
        }
        flights.retain(|f| a.flights.contains(&f.id));
    }
    let cfg = MavsimConfig {
        to: a.to,
        version: if a.mavlink == 1 {
            MavlinkVersion::V1
        } else {
            MavlinkVersion::V2
        },
        message,
        speed: a.speed,
        first_sysid: a.first_sysid,
    };
    for (i, f) in flights.iter().enumerate() {
        eprintln!(
            "flight {} as system {} ({} samples)",
            f.id,
            a.first_sysid + i as u32,
            f.samples.len()
        );
    }
    let sent = run(&cfg, &flights, a.tlog.as_deref())?;
    println!("{}", serde_json::to_string(&sent)?);
    Ok(())
}
