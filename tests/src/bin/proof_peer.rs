//! The second OS process of the iceoryx2 proof test. `proof-peer PREFIX MESSAGE` publishes
//! MESSAGE on the service `PREFIX/ping` until the test answers on `PREFIX/pong` with the same
//! bytes reversed, then exits 0 — a real round trip between two processes. Gives up after 20 s.

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use std::time::{Duration, Instant};

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let (Some(prefix), Some(message)) = (args.next(), args.next()) else {
        anyhow::bail!("usage: proof-peer PREFIX MESSAGE");
    };
    let node = NodeBuilder::new().create::<ipc::Service>()?;
    let ping = node
        .service_builder(&format!("{prefix}/ping").as_str().try_into()?)
        .publish_subscribe::<[u8]>()
        .open_or_create()?;
    let pong = node
        .service_builder(&format!("{prefix}/pong").as_str().try_into()?)
        .publish_subscribe::<[u8]>()
        .open_or_create()?;
    let publisher = ping.publisher_builder().initial_max_slice_len(message.len()).create()?;
    let subscriber = pong.subscriber_builder().create()?;
    let expected: Vec<u8> = message.bytes().rev().collect();

    let deadline = Instant::now() + Duration::from_secs(20);
    while Instant::now() < deadline {
        publisher.update_connections()?;
        let sample = publisher.loan_slice_uninit(message.len())?;
        sample.write_from_slice(message.as_bytes()).send()?;
        node.wait(Duration::from_millis(20))?;
        if let Some(sample) = subscriber.receive()? {
            anyhow::ensure!(
                sample.payload() == expected.as_slice(),
                "unexpected answer: {:?}",
                sample.payload()
            );
            return Ok(());
        }
    }
    anyhow::bail!("no answer on {prefix}/pong within 20 s")
}
