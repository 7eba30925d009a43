//! The emulator's root CA and the robot's certificate, made fresh at each
//! start: the robot's names are the Spot services' authorities, so a
//! client checks them as it checks a real robot's against Boston
//! Dynamics' root CA.

use std::io::Write;
use std::path::Path;

use super::Behaviour;

/// The names the robot's certificate holds.
pub const ROBOT_NAMES: &[&str] = &[
    spot_api::client::AUTH_AUTHORITY,
    spot_api::client::API_AUTHORITY,
    "*.spot.robot",
];

/// The root CA file in the emulator's folder.
pub const CA_FILE: &str = "ca.pem";
/// The login's user name file.
pub const USERNAME_FILE: &str = "username";
/// The password file (readable by its owner alone).
pub const PASSWORD_FILE: &str = "password";

/// A root CA and the robot's certificate and key it signed, PEM.
#[derive(Debug)]
pub struct Identity {
    /// The root CA's certificate: what clients trust.
    pub ca_pem: String,
    /// The robot's certificate.
    pub robot_cert_pem: String,
    /// The robot's private key.
    pub robot_key_pem: String,
}

impl Identity {
    /// A fresh CA and robot certificate.
    pub fn generate() -> Result<Self, rcgen::Error> {
        use rcgen::{BasicConstraints, CertificateParams, DnType, IsCa, KeyPair};
        let mut ca = CertificateParams::new(Vec::<String>::new())?;
        ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        ca.distinguished_name
            .push(DnType::CommonName, "autopractice Spot emulator root CA");
        let ca_key = KeyPair::generate()?;
        let ca = rcgen::CertifiedIssuer::self_signed(ca, ca_key)?;
        let mut robot = CertificateParams::new(
            ROBOT_NAMES
                .iter()
                .map(|s| (*s).to_owned())
                .collect::<Vec<_>>(),
        )?;
        robot
            .distinguished_name
            .push(DnType::CommonName, "spot emulator");
        let robot_key = KeyPair::generate()?;
        let robot_cert = robot.signed_by(&robot_key, &ca)?;
        Ok(Self {
            ca_pem: ca.pem(),
            robot_cert_pem: robot_cert.pem(),
            robot_key_pem: robot_key.serialize_pem(),
        })
    }

    /// Writes the CA and the login into `dir` for the clients.
    pub fn write(&self, dir: &Path, behaviour: &Behaviour) -> anyhow::Result<()> {
        use anyhow::Context;
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        write_file(&dir.join(CA_FILE), &self.ca_pem, false)?;
        write_file(&dir.join(USERNAME_FILE), &behaviour.username, false)?;
        write_file(&dir.join(PASSWORD_FILE), &behaviour.password, true)
    }
}

/// Writes `text` to `path`, readable by this user alone when `private`.
pub fn write_file(path: &Path, text: &str, private: bool) -> anyhow::Result<()> {
    use anyhow::Context;
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create(true).truncate(true);
    if private {
        use std::os::unix::fs::OpenOptionsExt;
        options.mode(0o600);
    }
    options
        .open(path)
        .and_then(|mut f| f.write_all(text.as_bytes()))
        .with_context(|| format!("writing {}", path.display()))
}
