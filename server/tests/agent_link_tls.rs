//! The agent's server link over TLS (`wss://`), as deployed behind a TLS-terminating proxy:
//! a rustls acceptor in front of the real server (the proxy), the real `agent::server_link`
//! client trusting the clinic's own CA (`--server-ca`). Certificates in `fixtures/tls`: a test
//! CA and a `localhost` / 127.0.0.1 server certificate it signed (valid until 2126).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use agent::server_link::spool::Spool;
use agent::server_link::{LinkConfig, spawn_link, tls_config};
use rustls_pki_types::pem::PemObject;
use rustls_pki_types::{CertificateDer, PrivateKeyDer};
use server::live::LiveSettings;
use tokio::net::{TcpListener, TcpStream};

mod common;
use common::*;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/tls")
        .join(name)
}

/// A TLS terminator on 127.0.0.1 (any port) forwarding every connection to `backend`.
async fn tls_proxy(backend: std::net::SocketAddr) -> std::net::SocketAddr {
    let certs = CertificateDer::pem_file_iter(fixture("server.pem"))
        .expect("server.pem")
        .collect::<Result<Vec<_>, _>>()
        .expect("certificates");
    let key = PrivateKeyDer::from_pem_file(fixture("server.key")).expect("server.key");
    #[allow(deprecated)] // the workspace's provider, as in the agent
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let config = rustls::ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .expect("versions")
        .with_no_client_auth()
        .with_single_cert(certs, key)
        .expect("server certificate");
    let acceptor = tokio_rustls::TlsAcceptor::from(Arc::new(config));
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = listener.local_addr().expect("addr");
    tokio::spawn(async move {
        while let Ok((tcp, _)) = listener.accept().await {
            let acceptor = acceptor.clone();
            tokio::spawn(async move {
                let Ok(mut tls) = acceptor.accept(tcp).await else {
                    return;
                };
                let Ok(mut upstream) = TcpStream::connect(backend).await else {
                    return;
                };
                let _ = tokio::io::copy_bidirectional(&mut tls, &mut upstream).await;
            });
        }
    });
    addr
}

fn wss_link(
    c: &Clinic,
    url: &str,
    token: &str,
    tls: Option<Arc<rustls::ClientConfig>>,
    name: &str,
) -> agent::server_link::LinkHandle {
    let spool = Arc::new(Spool::open(c.spool_dir.join(name), 1 << 30).expect("spool"));
    let mut cfg = LinkConfig::new(url, token);
    cfg.backoff_min = Duration::from_millis(20);
    cfg.backoff_max = Duration::from_millis(200);
    cfg.tls = tls;
    spawn_link(cfg, spool, Arc::new(tokio::sync::Notify::new()))
}

#[tokio::test]
async fn an_agent_trusting_the_clinic_ca_is_welcomed_over_wss_and_an_untrusting_one_is_not() {
    let c = clinic().await;
    let s = Server::start(&c.db_url, None, LiveSettings::default());
    let t = therapist(&c, &s, "a@clinic.example").await;
    let proxy = tls_proxy(s.addr).await;
    let url = format!("wss://localhost:{}/api/v1/agents/ws", proxy.port());

    // Public roots only: the test CA is unknown, the handshake fails, no welcome.
    let public_only = tls_config(None).expect("public roots");
    let mut refused = wss_link(&c, &url, &t.home_token, Some(public_only), "untrusting");
    let welcomed = tokio::time::timeout(
        Duration::from_secs(2),
        refused.status.wait_for(|st| st.connected),
    )
    .await
    .is_ok();
    assert!(
        !welcomed,
        "a server certificate from an unknown CA must not be accepted"
    );
    let why = refused
        .status
        .borrow()
        .last_error
        .clone()
        .unwrap_or_default();
    assert!(
        why.to_lowercase().contains("certificate") || why.contains("UnknownIssuer"),
        "refused for the certificate: {why}"
    );
    refused.shutdown().await;

    // With the clinic's CA: welcomed through the proxy, as over ws://.
    let trusting = tls_config(Some(&fixture("ca.pem"))).expect("clinic CA");
    let mut h = wss_link(&c, &url, &t.home_token, Some(trusting), "trusting");
    assert_eq!(connected(&mut h).await, t.home_id);
    h.shutdown().await;
}

#[test]
fn a_bad_ca_file_is_refused_naming_the_file() {
    let missing = fixture("no-such-ca.pem");
    let e = tls_config(Some(&missing)).expect_err("missing file");
    assert!(e.contains("no-such-ca.pem"), "{e}");
    let not_pem = fixture("../tls"); // a directory, not a PEM file
    assert!(tls_config(Some(&not_pem)).is_err());
    let empty = tempfile::NamedTempFile::new().expect("temp file");
    let e = tls_config(Some(empty.path())).expect_err("no certificate");
    assert!(e.contains("no PEM certificate"), "{e}");
}
