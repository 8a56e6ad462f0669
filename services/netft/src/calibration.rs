//! The sensor's calibration as the Net F/T box describes it: its web server's `netftapi2.xml`
//! (the active configuration's counts per force and per torque, their units, the calibration's
//! serial number and rated loads), read as ATI's own demo and common drivers read it. A config
//! value overrides what the box says; a difference between the two is reported.

use std::net::SocketAddr;
use std::time::Duration;

/// A unit of force the box can be configured for (`cfgfu`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ForceUnit {
    /// Pound-force (code 1).
    Lbf,
    /// Newton (code 2).
    N,
    /// Kilopound-force (code 3).
    Klbf,
    /// Kilonewton (code 4).
    KN,
    /// Kilogram-force (code 5).
    Kgf,
    /// Gram-force (code 6).
    Gf,
}

/// A unit of torque the box can be configured for (`cfgtu`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TorqueUnit {
    /// Pound-force inch (code 1).
    LbfIn,
    /// Pound-force foot (code 2).
    LbfFt,
    /// Newton metre (code 3).
    Nm,
    /// Newton millimetre (code 4).
    Nmm,
    /// Kilogram-force centimetre (code 5).
    KgfCm,
    /// Kilonewton metre (code 6).
    KNm,
}

const LBF_N: f64 = 4.448_221_615_260_5;
const KGF_N: f64 = 9.806_65;

impl ForceUnit {
    /// Every unit, by code order.
    pub const ALL: [Self; 6] = [Self::Lbf, Self::N, Self::Klbf, Self::KN, Self::Kgf, Self::Gf];

    /// The box's code of the unit.
    pub fn code(self) -> u32 {
        Self::ALL.iter().position(|u| *u == self).map_or(0, |i| i as u32 + 1)
    }

    /// The unit of a code, if it is one.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.get((code as usize).checked_sub(1)?).copied()
    }

    /// The name the box's web pages give it (`scfgfu`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Lbf => "lbf",
            Self::N => "N",
            Self::Klbf => "klbf",
            Self::KN => "kN",
            Self::Kgf => "kgf",
            Self::Gf => "gf",
        }
    }

    /// The unit of a name, ignoring case.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|u| u.name().eq_ignore_ascii_case(name.trim()))
    }

    /// Newtons in one of the unit.
    pub fn newtons(self) -> f64 {
        match self {
            Self::Lbf => LBF_N,
            Self::N => 1.0,
            Self::Klbf => 1000.0 * LBF_N,
            Self::KN => 1000.0,
            Self::Kgf => KGF_N,
            Self::Gf => KGF_N / 1000.0,
        }
    }
}

impl TorqueUnit {
    /// Every unit, by code order.
    pub const ALL: [Self; 6] =
        [Self::LbfIn, Self::LbfFt, Self::Nm, Self::Nmm, Self::KgfCm, Self::KNm];

    /// The box's code of the unit.
    pub fn code(self) -> u32 {
        Self::ALL.iter().position(|u| *u == self).map_or(0, |i| i as u32 + 1)
    }

    /// The unit of a code, if it is one.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.get((code as usize).checked_sub(1)?).copied()
    }

    /// The name the box's web pages give it (`scfgtu`).
    pub fn name(self) -> &'static str {
        match self {
            Self::LbfIn => "lbf-in",
            Self::LbfFt => "lbf-ft",
            Self::Nm => "Nm",
            Self::Nmm => "Nmm",
            Self::KgfCm => "kgf-cm",
            Self::KNm => "kNm",
        }
    }

    /// The unit of a name, ignoring case and a dash or dot between its parts ("N-m", "N.m").
    pub fn from_name(name: &str) -> Option<Self> {
        let plain = |s: &str| s.chars().filter(|c| c.is_ascii_alphanumeric()).collect::<String>();
        let wanted = plain(name).to_ascii_lowercase();
        Self::ALL.into_iter().find(|u| plain(u.name()).to_ascii_lowercase() == wanted)
    }

    /// Newton-metres in one of the unit.
    pub fn newton_metres(self) -> f64 {
        match self {
            Self::LbfIn => LBF_N * 0.0254,
            Self::LbfFt => LBF_N * 0.3048,
            Self::Nm => 1.0,
            Self::Nmm => 0.001,
            Self::KgfCm => KGF_N * 0.01,
            Self::KNm => 1000.0,
        }
    }
}

/// The active configuration of a Net F/T box.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// Counts per unit of force (`cfgcpf`).
    pub counts_per_force: f64,
    /// Counts per unit of torque (`cfgcpt`).
    pub counts_per_torque: f64,
    /// The force unit the counts are per (`cfgfu`, or `scfgfu` by name).
    pub force_unit: ForceUnit,
    /// The torque unit (`cfgtu`, or `scfgtu`).
    pub torque_unit: TorqueUnit,
    /// The calibration's serial number (`calsn`, else the box's `setserial`), if given.
    pub serial: String,
    /// The configuration's name (`cfgnam`), if given.
    pub name: String,
    /// The rated load of each axis in the configured units (`cfgmr`, six values separated by
    /// `;`), if given.
    pub rated: Option<[f64; 6]>,
    /// The RDT output rate, Hz (`comrdtrate`), if given.
    pub rdt_rate_hz: Option<u32>,
}

impl Default for Calibration {
    /// A calibration of 1,000,000 counts per newton and per newton-metre, as most are.
    fn default() -> Self {
        Self {
            counts_per_force: 1_000_000.0,
            counts_per_torque: 1_000_000.0,
            force_unit: ForceUnit::N,
            torque_unit: TorqueUnit::Nm,
            serial: String::new(),
            name: String::new(),
            rated: None,
            rdt_rate_hz: None,
        }
    }
}

/// The box's configuration could not be read.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// No answer from its web server, or not a page.
    #[error("{url}: {detail}")]
    Http {
        /// The document's address.
        url: String,
        /// What went wrong.
        detail: String,
    },
    /// The document is not the configuration the box serves.
    #[error("{url}: not a Net F/T configuration: {detail}")]
    Document {
        /// The document's address (or its file).
        url: String,
        /// What is missing or wrong.
        detail: String,
    },
}

impl Calibration {
    /// Counts per newton.
    pub fn counts_per_newton(&self) -> f64 {
        self.counts_per_force / self.force_unit.newtons()
    }

    /// Counts per newton-metre.
    pub fn counts_per_newton_metre(&self) -> f64 {
        self.counts_per_torque / self.torque_unit.newton_metres()
    }

    /// The rated force (the largest of Fx, Fy, Fz), N, and torque (of Tx, Ty, Tz), N·m, if the
    /// box gives its ratings.
    pub fn rated_si(&self) -> Option<(f64, f64)> {
        let r = self.rated?;
        let force = r[..3].iter().fold(0.0f64, |m, v| m.max(v.abs())) * self.force_unit.newtons();
        let torque =
            r[3..].iter().fold(0.0f64, |m, v| m.max(v.abs())) * self.torque_unit.newton_metres();
        (force > 0.0 && torque > 0.0).then_some((force, torque))
    }

    /// Reads `netftapi2.xml` as the box serves it; `url` names it in errors.
    pub fn parse(xml: &str, url: &str) -> Result<Self, CalibrationError> {
        let bad = |detail: String| CalibrationError::Document { url: url.to_owned(), detail };
        let doc = roxmltree::Document::parse(xml).map_err(|e| bad(format!("not XML ({e})")))?;
        let root = doc.root_element();
        if !root.has_tag_name("netft") {
            return Err(bad(format!(
                "its root element is <{}>, not <netft>",
                root.tag_name().name()
            )));
        }
        let text = |tag: &str| {
            root.children()
                .find(|n| n.is_element() && n.tag_name().name().eq_ignore_ascii_case(tag))
                .and_then(|n| n.text())
                .map(str::trim)
                .filter(|t| !t.is_empty())
        };
        let number = |tag: &str| -> Result<f64, CalibrationError> {
            let value = text(tag).ok_or_else(|| bad(format!("no <{tag}>")))?;
            value
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite() && *v > 0.0)
                .ok_or_else(|| bad(format!("<{tag}> is {value:?}, not a positive number")))
        };
        let counts_per_force = number("cfgcpf")?;
        let counts_per_torque = number("cfgcpt")?;
        let code = |tag: &str| text(tag).and_then(|t| t.parse::<u32>().ok());
        let force_unit = match (code("cfgfu"), text("scfgfu")) {
            (Some(c), _) => ForceUnit::from_code(c)
                .ok_or_else(|| bad(format!("<cfgfu> {c} is no force unit (1..=6)")))?,
            (None, Some(name)) => ForceUnit::from_name(name)
                .ok_or_else(|| bad(format!("<scfgfu> {name:?} is no force unit")))?,
            (None, None) => return Err(bad("no force unit (<cfgfu> or <scfgfu>)".into())),
        };
        let torque_unit = match (code("cfgtu"), text("scfgtu")) {
            (Some(c), _) => TorqueUnit::from_code(c)
                .ok_or_else(|| bad(format!("<cfgtu> {c} is no torque unit (1..=6)")))?,
            (None, Some(name)) => TorqueUnit::from_name(name)
                .ok_or_else(|| bad(format!("<scfgtu> {name:?} is no torque unit")))?,
            (None, None) => return Err(bad("no torque unit (<cfgtu> or <scfgtu>)".into())),
        };
        let rated = text("cfgmr").and_then(|t| {
            let values: Vec<f64> = t
                .split(';')
                .filter_map(|v| v.trim().parse().ok())
                .filter(|v: &f64| v.is_finite())
                .collect();
            <[f64; 6]>::try_from(values).ok()
        });
        Ok(Self {
            counts_per_force,
            counts_per_torque,
            force_unit,
            torque_unit,
            serial: text("calsn").or_else(|| text("setserial")).unwrap_or_default().to_owned(),
            name: text("cfgnam").unwrap_or_default().to_owned(),
            rated,
            rdt_rate_hz: code("comrdtrate"),
        })
    }

    /// The document a box with this calibration serves (the fake Net F/T's).
    pub fn to_xml(&self) -> String {
        let rated = self.rated.map_or_else(String::new, |r| {
            let values: Vec<String> = r.iter().map(|v| format!("{v}")).collect();
            format!("<cfgmr>{}</cfgmr>", values.join(";"))
        });
        let rate =
            self.rdt_rate_hz.map_or_else(String::new, |r| format!("<comrdtrate>{r}</comrdtrate>"));
        format!(
            "<?xml version=\"1.0\" encoding=\"utf-8\"?>\n<netft>\
             <setserial>{serial}</setserial><setcfgsel>0</setcfgsel><cfgnam>{name}</cfgnam>\
             <calsn>{serial}</calsn><cfgcpf>{cpf}</cfgcpf><cfgcpt>{cpt}</cfgcpt>\
             <cfgfu>{fu}</cfgfu><cfgtu>{tu}</cfgtu><scfgfu>{sfu}</scfgfu><scfgtu>{stu}</scfgtu>\
             {rated}<comrdte>1</comrdte>{rate}</netft>\n",
            serial = xml_text(&self.serial),
            name = xml_text(&self.name),
            cpf = self.counts_per_force,
            cpt = self.counts_per_torque,
            fu = self.force_unit.code(),
            tu = self.torque_unit.code(),
            sfu = self.force_unit.name(),
            stu = self.torque_unit.name(),
        )
    }

    /// In words, for logs and checks: "1000000 counts/N, 1000000 counts/Nm (FT12345)".
    pub fn describe(&self) -> String {
        let serial =
            if self.serial.is_empty() { String::new() } else { format!(" ({})", self.serial) };
        format!(
            "{} counts/{}, {} counts/{}{serial}",
            self.counts_per_force,
            self.force_unit.name(),
            self.counts_per_torque,
            self.torque_unit.name()
        )
    }
}

fn xml_text(text: &str) -> String {
    text.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

/// The address of a box's configuration document: its web server on `http_port` at the
/// sensor's IP address.
pub fn document_url(sensor: SocketAddr, http_port: u16) -> String {
    let host = SocketAddr::new(sensor.ip(), http_port);
    format!("http://{host}/netftapi2.xml")
}

/// Reads the box's active configuration from its web server.
pub fn fetch(
    sensor: SocketAddr,
    http_port: u16,
    timeout: Duration,
) -> Result<Calibration, CalibrationError> {
    let url = document_url(sensor, http_port);
    let http = |detail: String| CalibrationError::Http { url: url.clone(), detail };
    let agent: ureq::Agent =
        ureq::Agent::config_builder().timeout_global(Some(timeout)).build().into();
    let mut response = agent.get(&url).call().map_err(|e| http(e.to_string()))?;
    let body = response
        .body_mut()
        .with_config()
        .limit(1 << 20)
        .read_to_string()
        .map_err(|e| http(format!("reading the page: {e}")))?;
    Calibration::parse(&body, &url)
}

/// How the driver turns counts into newtons and newton-metres, and where that came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Scale {
    /// Counts per newton.
    pub counts_per_newton: f64,
    /// Counts per newton-metre.
    pub counts_per_newton_metre: f64,
    /// The measuring ranges, N and N·m (0: not checked): the config's, else the box's ratings.
    pub force_range_n: f64,
    /// See `force_range_n`.
    pub torque_range_nm: f64,
    /// Where the counts came from, in words.
    pub source: String,
    /// The config's counts against a box that says otherwise, in words.
    pub mismatch: Option<String>,
}

impl Scale {
    /// No calibration yet: nothing is scaled by it (the driver asks for no records until it
    /// has one).
    pub const UNKNOWN: Scale = Scale {
        counts_per_newton: 1.0,
        counts_per_newton_metre: 1.0,
        force_range_n: 0.0,
        torque_range_nm: 0.0,
        source: String::new(),
        mismatch: None,
    };
}

/// Counts per unit that differ by more than this fraction are a mismatch.
const MISMATCH: f64 = 1e-6;

/// The counts the driver uses: the config's where it gives them, the box's (`from_box`, read
/// from its web server) for the rest. A value the config leaves out and the box cannot give is
/// an error that says what to do.
pub fn resolve(
    config: &crate::NetFtConfig,
    from_box: Result<Calibration, CalibrationError>,
) -> Result<Scale, CalibrationError> {
    let (force, torque) = (config.counts_per_force, config.counts_per_torque);
    let cal = match (from_box, force, torque) {
        (Ok(cal), _, _) => Some(cal),
        (Err(_), Some(_), Some(_)) => None,
        (Err(error), _, _) => {
            let missing = match (force, torque) {
                (None, None) => "counts-per-force and counts-per-torque",
                (None, Some(_)) => "counts-per-force",
                _ => "counts-per-torque",
            };
            let hint = format!(
                "; the netft config gives no {missing}, so the calibration must come from the \
                 box: check its address and web server (http-port), or give {missing} (counts \
                 per newton and newton-metre, from the box's configuration page)"
            );
            return Err(match error {
                CalibrationError::Http { url, detail } => {
                    CalibrationError::Http { url, detail: detail + &hint }
                }
                CalibrationError::Document { url, detail } => {
                    CalibrationError::Document { url, detail: detail + &hint }
                }
            });
        }
    };
    let from_cal = |f: fn(&Calibration) -> f64| cal.as_ref().map(f);
    let box_force = from_cal(Calibration::counts_per_newton);
    let box_torque = from_cal(Calibration::counts_per_newton_metre);
    let mut differences = Vec::new();
    for (key, unit, given, boxed) in [
        ("counts-per-force", "N", force, box_force),
        ("counts-per-torque", "Nm", torque, box_torque),
    ] {
        if let (Some(given), Some(boxed)) = (given, boxed)
            && ((given - boxed) / boxed).abs() > MISMATCH
        {
            differences.push(format!(
                "{key} = {given} counts/{unit} where the box says {boxed:.6} counts/{unit}"
            ));
        }
    }
    let described = cal.as_ref().map(Calibration::describe);
    let mismatch = (!differences.is_empty()).then(|| {
        format!(
            "the netft config's {} (box: {}); the config's values are used",
            differences.join(" and "),
            described.clone().unwrap_or_default()
        )
    });
    // Without the box both values are the config's (a missing one returned above).
    let source = match (&described, force.is_some(), torque.is_some()) {
        (None, _, _) | (_, true, true) => "the netft config".to_owned(),
        (Some(d), false, false) => format!("the box: {d}"),
        (Some(d), _, _) => format!("the netft config and the box: {d}"),
    };
    let rated = cal.as_ref().and_then(Calibration::rated_si);
    let range =
        |given: f64, rated: Option<f64>| if given > 0.0 { given } else { rated.unwrap_or(0.0) };
    Ok(Scale {
        counts_per_newton: force.or(box_force).unwrap_or(1.0),
        counts_per_newton_metre: torque.or(box_torque).unwrap_or(1.0),
        force_range_n: range(config.force_range_n, rated.map(|r| r.0)),
        torque_range_nm: range(config.torque_range_nm, rated.map(|r| r.1)),
        source,
        mismatch,
    })
}

#[cfg(test)]
impl Scale {
    /// The config's counts as they are, without a box (1,000,000 where it gives none).
    pub(crate) fn given(config: &crate::NetFtConfig) -> Self {
        Self {
            counts_per_newton: config.counts_per_force.unwrap_or(1_000_000.0),
            counts_per_newton_metre: config.counts_per_torque.unwrap_or(1_000_000.0),
            force_range_n: config.force_range_n,
            torque_range_nm: config.torque_range_nm,
            source: "the netft config".into(),
            mismatch: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A page as a Net F/T box serves it (the tags of ATI's manual; other tags are ignored).
    const BOX: &str = "<?xml version=\"1.0\"?>\r\n<netft><setserial>FT24092</setserial>\
        <setfwver>3.0.12</setfwver><setcfgsel>2</setcfgsel><cfgnam>sanding</cfgnam>\
        <cfgcalsel>0</cfgcalsel><cfgcpf>1000000</cfgcpf><cfgcpt>1000000</cfgcpt>\
        <cfgfu>1</cfgfu><cfgtu>1</cfgtu><scfgfu>lbf</scfgfu><scfgtu>lbf-in</scfgtu>\
        <cfgmr>150;150;450;100;100;100</cfgmr><comrdtrate>7000</comrdtrate></netft>";

    #[test]
    fn a_boxs_page_gives_its_counts_units_ratings_and_serial() {
        let cal = Calibration::parse(BOX, "box").unwrap();
        assert_eq!((cal.force_unit, cal.torque_unit), (ForceUnit::Lbf, TorqueUnit::LbfIn));
        assert!((cal.counts_per_newton() - 1e6 / LBF_N).abs() < 1e-6);
        assert!((cal.counts_per_newton_metre() - 1e6 / (LBF_N * 0.0254)).abs() < 1e-3);
        let (force, torque) = cal.rated_si().unwrap();
        assert!(
            (force - 450.0 * LBF_N).abs() < 1e-9 && (torque - 100.0 * LBF_N * 0.0254).abs() < 1e-9
        );
        assert_eq!(
            (cal.serial.as_str(), cal.name.as_str(), cal.rdt_rate_hz),
            ("FT24092", "sanding", Some(7000))
        );
    }

    #[test]
    fn the_fakes_page_reads_back_as_its_calibration() {
        for (fu, tu) in ForceUnit::ALL.into_iter().zip(TorqueUnit::ALL) {
            let cal = Calibration {
                counts_per_force: 1_234_567.0,
                counts_per_torque: 89.5,
                force_unit: fu,
                torque_unit: tu,
                serial: "FT<0>&1".into(),
                name: "fake".into(),
                rated: Some([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
                rdt_rate_hz: Some(1000),
            };
            assert_eq!(Calibration::parse(&cal.to_xml(), "fake").unwrap(), cal);
        }
        // Units by name only, as older firmware gives them.
        let named = BOX
            .replace("<cfgfu>1</cfgfu><cfgtu>1</cfgtu>", "")
            .replace("lbf-in", "N-m")
            .replace(">lbf<", ">N<");
        let cal = Calibration::parse(&named, "box").unwrap();
        assert_eq!((cal.force_unit, cal.torque_unit), (ForceUnit::N, TorqueUnit::Nm));
    }

    #[test]
    fn a_page_that_is_not_a_configuration_is_named() {
        let cases = [
            ("<html><body>Login</body></html>", "<netft>"),
            ("not xml", "not XML"),
            ("<netft><cfgcpt>1</cfgcpt><cfgfu>2</cfgfu><cfgtu>3</cfgtu></netft>", "no <cfgcpf>"),
            (
                "<netft><cfgcpf>0</cfgcpf><cfgcpt>1</cfgcpt><cfgfu>2</cfgfu><cfgtu>3</cfgtu></netft>",
                "<cfgcpf> is \"0\"",
            ),
            (
                "<netft><cfgcpf>1</cfgcpf><cfgcpt>1</cfgcpt><cfgfu>9</cfgfu><cfgtu>3</cfgtu></netft>",
                "<cfgfu> 9",
            ),
            (
                "<netft><cfgcpf>1</cfgcpf><cfgcpt>1</cfgcpt><cfgfu>2</cfgfu></netft>",
                "no torque unit",
            ),
        ];
        for (page, expected) in cases {
            let error =
                Calibration::parse(page, "http://box/netftapi2.xml").unwrap_err().to_string();
            assert!(
                error.contains("http://box/netftapi2.xml") && error.contains(expected),
                "{page}: {error}"
            );
        }
    }

    #[test]
    fn the_config_overrides_the_box_and_a_difference_is_reported() {
        let boxed = || Calibration::parse(BOX, "http://box/netftapi2.xml");
        let config = crate::NetFtConfig::default();
        // Nothing given: the box's counts, per newton.
        let scale = resolve(&config, boxed()).unwrap();
        assert!((scale.counts_per_newton - 1e6 / LBF_N).abs() < 1e-6, "{scale:?}");
        assert!(scale.source.contains("the box") && scale.mismatch.is_none(), "{scale:?}");
        assert!((scale.force_range_n - 450.0 * LBF_N).abs() < 1e-9, "the box's rating");
        // Both given and different from the box's: the config's, the difference named.
        let given = crate::NetFtConfig {
            counts_per_force: Some(1e6),
            counts_per_torque: Some(1e6),
            force_range_n: 500.0,
            ..config.clone()
        };
        let scale = resolve(&given, boxed()).unwrap();
        assert_eq!((scale.counts_per_newton, scale.counts_per_newton_metre), (1e6, 1e6));
        assert_eq!(scale.force_range_n, 500.0, "the config's range");
        let mismatch = scale.mismatch.unwrap();
        assert!(
            mismatch.contains("counts-per-force = 1000000") && mismatch.contains("FT24092"),
            "{mismatch}"
        );
        // Both given, no box: the config's, silently.
        let lost = || {
            Err(CalibrationError::Http {
                url: "http://box/netftapi2.xml".into(),
                detail: "refused".into(),
            })
        };
        let scale = resolve(&given, lost()).unwrap();
        assert!(scale.mismatch.is_none() && scale.source == "the netft config");
        // One left out and no box: an error naming the page and the key.
        let half = crate::NetFtConfig { counts_per_torque: None, ..given };
        let error = resolve(&half, lost()).unwrap_err().to_string();
        assert!(
            error.contains("http://box/netftapi2.xml") && error.contains("no counts-per-torque"),
            "{error}"
        );
        // One left out, the box there: the other from it.
        let scale = resolve(&half, boxed()).unwrap();
        assert_eq!(scale.counts_per_newton, 1e6);
        assert!((scale.counts_per_newton_metre - 1e6 / (LBF_N * 0.0254)).abs() < 1e-3);
    }
}
