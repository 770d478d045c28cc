//! `iob status`: asks a running learner how the run goes.

use anyhow::Result;
use iob_runtime::status;

#[derive(clap::Args, Debug)]
pub struct StatusArgs {
    /// The learner's gRPC address.
    #[arg(long, value_name = "ADDR", default_value = status::DEFAULT_ADDR)]
    pub addr: String,
    /// Shared secret, if the learner was started with distributed.token.
    #[arg(long, env = "IOB_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: StatusArgs) -> Result<()> {
    let reply = status::query(&args.addr, args.token.as_deref())?;
    if args.json {
        println!("{}", status::to_json(&reply));
    } else {
        print!("{}", status::to_table(&reply));
    }
    Ok(())
}
