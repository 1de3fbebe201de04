//! `touchdown watch`: the wiring monitor (see `offline::watch`).

use std::io::Write;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use touchdown::bus::Mode;
use touchdown::offline::watch::{Watch, render};
use touchdown::pipeline::Pipeline;

use super::args::{WatchArgs, WatchFormat};

pub fn execute(a: WatchArgs) -> Result<()> {
    let (mut site, mut connect) = (a.site.clone(), a.connect.clone());
    if let Some(path) = &a.pipeline {
        let p = Pipeline::load(path, &[])?;
        site.get_or_insert(p.site.clone());
        if connect.is_empty() {
            connect = p.bus.listen.clone();
        }
    }
    let Some(site) = site else {
        bail!("name a pipeline file or --site");
    };
    if connect.is_empty() {
        bail!("no endpoint to connect to: --connect tcp/HOST:PORT (or a pipeline that listens)");
    }
    if !(a.wait >= 0.0 && a.interval > 0.0) {
        bail!("--wait must be >= 0 and --interval > 0");
    }
    let mode = if a.client { Mode::Client } else { Mode::Peer };
    let watch = Watch::open(&site, &connect, mode).context("opening the zenoh session")?;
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
