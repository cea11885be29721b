//! A shared-memory server in its own process, for the tests in `tests/shm.rs` and for trying
//! the transport by hand.
//!
//! `shm_echo NAME [echo|ack] [SPIN_MICROS]` binds `shm://NAME`, prints `ready` on stdout and
//! answers until stdin closes: `echo` (the default) returns each request unchanged, `ack`
//! returns the request's length as 8 little-endian bytes (an insert-like acknowledgement).
//! `SPIN_MICROS` overrides `ShmOptions::spin`.

use std::io::{BufRead, Write};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use maxent_proto::shm::{ShmOptions, ShmServer};

fn main() -> ExitCode {
    let mut args = std::env::args().skip(1);
    let Some(name) = args.next() else {
        eprintln!("usage: shm_echo NAME [echo|ack] [SPIN_MICROS]");
        return ExitCode::from(2);
    };
    let ack = match args.next().as_deref() {
        None | Some("echo") => false,
        Some("ack") => true,
        Some(other) => {
            eprintln!("unknown mode {other:?}; expected echo or ack");
            return ExitCode::from(2);
        }
    };
    let mut opts = ShmOptions::default();
    if let Some(spin) = args.next() {
        match spin.parse::<u64>() {
            Ok(us) => opts.spin = Duration::from_micros(us),
            Err(_) => {
                eprintln!("SPIN_MICROS must be a whole number, not {spin:?}");
                return ExitCode::from(2);
            }
        }
    }
    let server = match ShmServer::bind(&name, opts) {
        Ok(server) => server,
        Err(e) => {
            eprintln!("shm_echo: {e}");
            return ExitCode::FAILURE;
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    let on_eof = Arc::clone(&stop);
    std::thread::spawn(move || {
        for line in std::io::stdin().lock().lines() {
            if line.is_err() {
                break;
            }
        }
        on_eof.store(true, Ordering::Relaxed);
    });
    println!("ready");
    if std::io::stdout().flush().is_err() {
        return ExitCode::FAILURE;
    }
    let result = server.serve(
        |request| {
            if ack {
                (request.len() as u64).to_le_bytes().to_vec()
            } else {
                request.to_vec()
            }
        },
        &stop,
    );
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("shm_echo: {e}");
            ExitCode::FAILURE
        }
    }
}
