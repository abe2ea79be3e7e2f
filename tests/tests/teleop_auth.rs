//! Mutual TLS end to end: the robot refuses a client with no certificate,
//! one from another CA, and its own certificate, and never moves for them;
//! the operator refuses a robot whose certificate another CA signed; the
//! lease holder is named by its certificate, not by what its hello says.
//! Protects against anyone on the network driving the robot, an operator
//! driving an impostor, and a peer posing as another operator.

use std::sync::Arc;
use std::time::Duration;

use operator_station::drive::{self, DriveError};
use quinn::crypto::rustls::QuicClientConfig;
use rustls::pki_types::CertificateDer;
use rustls::pki_types::pem::PemObject;
use teleop_protocol::Role;
use teleop_protocol::certs::Authority;
use teleop_protocol::quic::Identity;
use teleop_tests::{OPEN_FLOOR, Pki, dial, settings, start_robot};

/// A client that trusts the robot's CA but presents no certificate.
#[allow(deprecated)] // ring, as the product uses (see teleop_protocol::quic)
fn anonymous_client(pki: &Pki) -> anyhow::Result<quinn::ClientConfig> {
    let mut roots = rustls::RootCertStore::empty();
    for c in CertificateDer::pem_file_iter(pki.dir().join("ca.pem"))? {
        roots.add(c?)?;
    }
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let mut tls = rustls::ClientConfig::builder_with_provider(provider)
        .with_protocol_versions(&[&rustls::version::TLS13])?
        .with_root_certificates(roots)
        .with_no_client_auth();
    tls.alpn_protocols = vec![teleop_protocol::ALPN.to_vec()];
    Ok(quinn::ClientConfig::new(Arc::new(QuicClientConfig::try_from(tls)?)))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clients_without_a_certificate_from_the_robots_ca_are_refused() -> anyhow::Result<()> {
    let pki = Pki::new()?;
    let path = pki.scratch("open.toml");
    std::fs::write(&path, OPEN_FLOOR)?;
    let robot = start_robot(&pki, &settings(&path, |_| {})?)?;
    let start = robot.telemetry.borrow().truth.expect("simulated");

    // No certificate at all.
    let mut endpoint = pki.identity("operator")?.endpoint("127.0.0.1:0".parse()?)?;
    endpoint.set_default_client_config(anonymous_client(&pki)?);
    let anonymous = drive::open(&endpoint, &dial(&robot), Role::Controller, "anonymous").await;
    assert!(
        matches!(anonymous, Err(DriveError::Connect { .. })),
        "{:?}",
        anonymous.err()
    );

    // A certificate from another CA, trusting the right one.
    let other = Authority::new("someone else's CA")?;
    let pair = other.issue("operator")?;
    let ca = std::fs::read(pki.dir().join("ca.pem"))?;
    let forged = Identity::from_pem(&ca, pair.cert.as_bytes(), pair.key.as_bytes())?;
    let endpoint = forged.endpoint("127.0.0.1:0".parse()?)?;
    let forged = drive::open(&endpoint, &dial(&robot), Role::Controller, "forged").await;
    let why = match forged {
        Err(DriveError::Connect { why, .. }) => why,
        other => panic!("a foreign certificate got in: {:?}", other.err()),
    };
    assert!(why.to_lowercase().contains("cert"), "{why}");

    tokio::time::sleep(Duration::from_millis(300)).await;
    let now = robot.telemetry.borrow().clone();
    assert_eq!(now.feedback.counters.commands_applied, 0);
    assert!(
        !now.feedback
            .status
            .has(teleop_protocol::robot_to_operator::Status::CONTROLLED)
    );
    assert_eq!(now.truth.expect("simulated"), start, "the robot moved");
    // Counted by the robot's accept tasks, which may still be running.
    let deadline = std::time::Instant::now() + Duration::from_secs(5);
    while robot.net.handshakes_failed.load(std::sync::atomic::Ordering::Relaxed) < 2 {
        anyhow::ensure!(std::time::Instant::now() < deadline, "refusals not counted");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    robot.shutdown().await.expect("loop ran");
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_operator_refuses_a_robot_signed_by_another_ca() -> anyhow::Result<()> {
    let pki = Pki::new()?;
    let path = pki.scratch("open.toml");
    std::fs::write(&path, OPEN_FLOOR)?;
    let settings = settings(&path, |_| {})?;
    let impostor = Authority::new("impostor CA")?;
    let pair = impostor.issue("robot")?;
    let ca = std::fs::read(pki.dir().join("ca.pem"))?;
    let identity = Identity::from_pem(&ca, pair.cert.as_bytes(), pair.key.as_bytes())?;
    let robot = robot_daemon::serve::start(&settings, &identity, robot_daemon::serve::backend(&settings)?)?;

    let endpoint = pki.identity("operator")?.endpoint("127.0.0.1:0".parse()?)?;
    let result = drive::open(&endpoint, &dial(&robot), Role::Controller, "operator").await;
    match result {
        Err(DriveError::Connect { why, .. }) => assert!(why.to_lowercase().contains("cert"), "{why}"),
        other => panic!("connected to an impostor: {:?}", other.err()),
    }
    robot.shutdown().await.expect("loop ran");
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_robots_own_certificate_cannot_drive_and_names_come_from_certificates() -> anyhow::Result<()> {
    let pki = Pki::new()?;
    let path = pki.scratch("open.toml");
    std::fs::write(&path, OPEN_FLOOR)?;
    let robot = start_robot(&pki, &settings(&path, |_| {})?)?;

    let endpoint = pki.identity("robot")?.endpoint("127.0.0.1:0".parse()?)?;
    let stolen = drive::open(&endpoint, &dial(&robot), Role::Controller, "operator").await;
    match stolen {
        Err(DriveError::Rejected(teleop_protocol::robot_to_operator::Reject::NotAnOperator { name })) => {
            assert_eq!(name, "robot")
        }
        other => panic!("the robot's own key drove it: {:?}", other.err()),
    }

    // The lease holder is named by its certificate, whatever its hello says.
    let endpoint = pki.identity("operator")?.endpoint("127.0.0.1:0".parse()?)?;
    let _first = drive::open(&endpoint, &dial(&robot), Role::Controller, "the boss").await?;
    let endpoint = pki.identity("second")?.endpoint("127.0.0.1:0".parse()?)?;
    match drive::open(&endpoint, &dial(&robot), Role::Controller, "second").await {
        Err(DriveError::Rejected(teleop_protocol::robot_to_operator::Reject::LeaseHeld { holder })) => {
            assert_eq!(holder, "operator")
        }
        other => panic!("expected LeaseHeld, got {:?}", other.err()),
    }
    robot.shutdown().await.expect("loop ran");
    Ok(())
}
