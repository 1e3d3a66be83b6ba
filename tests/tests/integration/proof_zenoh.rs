//! zenoh works: two sessions in peer mode, one listening on a TCP loopback port and one
//! connecting to it, exchange a 1 MB payload with `CongestionControl::Block`.

use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

fn peer_config(listen: Option<&str>, connect: Option<&str>) -> zenoh::Config {
    let mut config = zenoh::Config::default();
    let set = |config: &mut zenoh::Config, key: &str, value: &str| {
        config.insert_json5(key, value).unwrap_or_else(|e| panic!("zenoh config {key}: {e}"));
    };
    set(&mut config, "mode", r#""peer""#);
    set(&mut config, "scouting/multicast/enabled", "false");
    set(&mut config, "transport/link/rx/buffer_size", "16777216");
    set(
        &mut config,
        "listen/endpoints",
        &format!("[{}]", listen.map(|e| format!("\"{e}\"")).unwrap_or_default()),
    );
    set(
        &mut config,
        "connect/endpoints",
        &format!("[{}]", connect.map(|e| format!("\"{e}\"")).unwrap_or_default()),
    );
    config
}

fn free_loopback_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port()
}

#[test]
fn two_peers_exchange_one_megabyte_over_tcp_loopback() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_loopback_port());
    let key = format!("pickfleet/test/{}", pickfleet_tests::unique_name("zenoh"));
    let listener = zenoh::open(peer_config(Some(&endpoint), None)).wait().expect("listening peer");
    let subscriber = listener.declare_subscriber(&key).wait().expect("subscriber");
    let connector =
        zenoh::open(peer_config(None, Some(&endpoint))).wait().expect("connecting peer");
    let publisher = connector
        .declare_publisher(&key)
        .congestion_control(CongestionControl::Block)
        .wait()
        .expect("publisher");

    // Wait until the subscription has reached the publishing peer, so nothing is sent into the void.
    let deadline = Instant::now() + Duration::from_secs(20);
    while !publisher.matching_status().wait().expect("matching status").matching() {
        assert!(Instant::now() < deadline, "the peers did not connect within 20 s");
        std::thread::sleep(Duration::from_millis(20));
    }

    let payload: Vec<u8> =
        (0..1_000_000u32).map(|i| (i.wrapping_mul(2654435761) >> 24) as u8).collect();
    publisher.put(payload.clone()).wait().expect("put");
    let sample = subscriber
        .recv_timeout(Duration::from_secs(20))
        .expect("subscriber channel open")
        .expect("the 1 MB sample arrives within 20 s");
    let received = sample.payload().to_bytes();
    assert_eq!(received.len(), payload.len());
    assert!(received.as_ref() == payload.as_slice(), "payload bytes differ");
    drop(publisher);
    connector.close().wait().expect("close connector");
    listener.close().wait().expect("close listener");
}
