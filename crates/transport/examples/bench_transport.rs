//! Transport throughput without the CLI: `cargo run --release -p iob-transport
//! --example bench_transport -- [iceoryx2|grpc] [actors] [batches]`. Prints one JSON
//! line per transport.

use iob_transport::bench::{BenchConfig, BenchTransport, bench_transport};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let kinds = match args.first().map(String::as_str) {
        None | Some("both") => vec![BenchTransport::Iceoryx2, BenchTransport::Grpc],
        Some(kind) => vec![kind.parse()?],
    };
    for transport in kinds {
        let mut config = BenchConfig::new(transport);
        if let Some(actors) = args.get(1) {
            config.actors = actors.parse()?;
        }
        if let Some(batches) = args.get(2) {
            config.batches_per_actor = batches.parse()?;
        }
        println!("{}", serde_json::to_string(&bench_transport(&config)?)?);
    }
    Ok(())
}
