//! iceoryx2 works between two OS processes: the `proof-peer` binary pings over shared memory
//! and this test answers.

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use pickfleet_tests::{ChildGuard, unique_name};
use std::process::Command;
use std::time::{Duration, Instant};

#[test]
fn two_processes_exchange_a_message_over_shared_memory() {
    let prefix = format!("pickfleet/test/{}", unique_name("proof"));
    let message = "hello from another process";
    let node = NodeBuilder::new().create::<ipc::Service>().expect("iceoryx2 node");
    let ping = node
        .service_builder(&format!("{prefix}/ping").as_str().try_into().expect("service name"))
        .publish_subscribe::<[u8]>()
        .open_or_create()
        .expect("ping service");
    let pong = node
        .service_builder(&format!("{prefix}/pong").as_str().try_into().expect("service name"))
        .publish_subscribe::<[u8]>()
        .open_or_create()
        .expect("pong service");
    let subscriber = ping.subscriber_builder().create().expect("subscriber");
    let publisher =
        pong.publisher_builder().initial_max_slice_len(message.len()).create().expect("publisher");

    let mut peer =
        ChildGuard::spawn(Command::new(env!("CARGO_BIN_EXE_proof-peer")).arg(&prefix).arg(message))
            .expect("spawn proof-peer");

    let deadline = Instant::now() + Duration::from_secs(20);
    let mut received = None;
    while received.is_none() && Instant::now() < deadline {
        node.wait(Duration::from_millis(10)).expect("node wait");
        if let Some(sample) = subscriber.receive().expect("receive") {
            received = Some(sample.payload().to_vec());
        }
    }
    let received = received.expect("the peer's message arrives within 20 s");
    assert_eq!(received, message.as_bytes());

    let answer: Vec<u8> = received.iter().rev().copied().collect();
    let status = loop {
        publisher.update_connections().expect("update connections");
        let sample = publisher.loan_slice_uninit(answer.len()).expect("loan");
        sample.write_from_slice(&answer).send().expect("send");
        if let Some(status) = peer.wait_timeout(Duration::from_millis(50)) {
            break status;
        }
        assert!(Instant::now() < deadline, "the peer did not take the answer within 20 s");
    };
    assert!(status.success(), "proof-peer exited with {status}");
}
