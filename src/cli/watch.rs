//! `touchdown watch`: the wiring monitor (see `touchdown::tools::watch`).

use std::io::Write;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use std::collections::BTreeMap;

use touchdown::bus::{BusConfig, Mode};
use touchdown::pipeline::Pipeline;
use touchdown::tools::watch::{Watch, render};

use super::args::{WatchArgs, WatchFormat};

pub fn execute(a: WatchArgs) -> Result<()> {
    let mut site = a.site.clone();
    let mut cfg = BusConfig {
        mode: if a.client { Mode::Client } else { Mode::Peer },
        connect: a.connect.clone(),
        ..BusConfig::default()
    };
    let mut expected = BTreeMap::new();
    if let Some(path) = &a.pipeline {
        let p = Pipeline::load(path, &[])?;
        site.get_or_insert(p.site.clone());
        // A client-mode pipeline's router, else its processes' listen endpoints.
        if cfg.connect.is_empty() {
            cfg.connect = match p.bus.mode {
                Mode::Client => p.bus.connect.clone(),
                Mode::Peer => p.bus.listen.clone(),
            };
        }
        if p.bus.mode == Mode::Client || !p.hosts.is_empty() {
            cfg.mode = Mode::Client;
        }
        cfg.certs = p.bus.certs.clone();
        expected = p
            .components
            .iter()
            .map(|e| (e.id.clone(), e.host.clone()))
            .collect();
    }
    if let Some(dir) = &a.certs {
        cfg.certs = Some(dir.clone());
    }
    cfg.identity = a.identity.clone();
    let Some(site) = site else {
        bail!("name a pipeline file or --site");
    };
    if cfg.connect.is_empty() {
        bail!("no endpoint to connect to: --connect tcp/HOST:PORT (or a pipeline that listens)");
    }
    if cfg.certs.is_some() && cfg.identity.is_none() {
        bail!(
            "the site uses certificates: say whose with --as NAME (a host, or an application's user)"
        );
    }
    if !(a.wait >= 0.0 && a.interval > 0.0) {
        bail!("--wait must be >= 0 and --interval > 0");
    }
    let watch = Watch::open_with(&site, &cfg, expected).context("opening the zenoh session")?;
    if a.once {
        std::thread::sleep(Duration::from_secs_f64(a.wait));
        let s = watch.snapshot();
        match a.format {
            WatchFormat::Json => println!("{}", serde_json::to_string_pretty(&s)?),
            WatchFormat::Text => print!("{}", render(&s)),
        }
        watch.close();
        return Ok(());
    }
    let term = console::Term::stdout();
    loop {
        let s = watch.snapshot();
        match a.format {
            WatchFormat::Json => println!("{}", serde_json::to_string(&s)?),
            WatchFormat::Text => {
                term.clear_screen()?;
                print!("{}", render(&s));
            }
        }
        std::io::stdout().flush()?;
        std::thread::sleep(Duration::from_secs_f64(a.interval));
    }
}
