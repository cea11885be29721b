//! `maxent health --addr URL [--service NAME]`: one call to the standard gRPC health service
//! (grpc.health.v1.Health/Check) of any maxent server; exit 0 when SERVING, 1 otherwise. This is
//! what the container health checks run (the images carry no other gRPC tool).

use anyhow::{bail, Context, Result};
use maxent_proto::serving::health_pb::{health_client::HealthClient, HealthCheckRequest};
use maxent_proto::serving::{endpoint, ClientSecurity};
use std::time::Duration;

#[derive(clap::Args, Debug)]
pub struct HealthArgs {
    /// The server: http://HOST:PORT, https://HOST:PORT (CA from MAXENT_TLS_CA) or unix:PATH.
    #[arg(long)]
    pub addr: String,
    /// The service to ask about ("" = the server as a whole).
    #[arg(long, default_value = "")]
    pub service: String,
    /// Give up after this many milliseconds.
    #[arg(long, default_value_t = 2000)]
    pub timeout_ms: u64,
}

pub fn run(a: HealthArgs) -> Result<()> {
    let timeout = Duration::from_millis(a.timeout_ms.max(1));
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let status = rt.block_on(async {
        let ep = endpoint(&a.addr, &ClientSecurity::from_env())?
            .connect_timeout(timeout)
            .timeout(timeout);
        let channel = ep
            .connect()
            .await
            .with_context(|| format!("connecting to {}", a.addr))?;
        let r = HealthClient::new(channel)
            .check(HealthCheckRequest {
                service: a.service.clone(),
            })
            .await
            .map_err(|s| anyhow::anyhow!("{}: {}", s.code(), s.message()))?;
        anyhow::Ok(r.into_inner().status())
    })?;
    let name = status.as_str_name();
    println!("{name}");
    if name != "SERVING" {
        bail!("{} is {name}", a.addr);
    }
    Ok(())
}
