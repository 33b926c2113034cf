//! Quantities with explicit units in plan and calibration files ("200 mm", "20 deg", "10 mm/s")
//! converted to SI (see ../shared/notes/conventions.md). A quantity is either a plain finite number
//! (already SI) or a string `"<number> <unit>"`; an unknown unit or a unit of another dimension is
//! an error that says which units the field accepts.

use thiserror::Error;

/// The physical dimension a field expects.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dimension {
    Length,
    Angle,
    Speed,
    Force,
    Torque,
    /// Linear stiffness N/m (also force per length, e.g. toughness N/m).
    Stiffness,
    /// Rotational stiffness N m/rad.
    AngularStiffness,
    Frequency,
    Time,
    /// Fracture toughness (energy per area = force per length).
    Toughness,
    Pressure,
    /// Force per area of engaged edge and indentation, N/m^2 (dimensionally a pressure).
    StiffnessPerLength,
    /// Slicing speed per newton, (m/s)/N.
    SpeedPerForce,
    /// Inverse time, 1/s (controller gains).
    Rate,
    /// Joint speed, rad/s.
    AngularSpeed,
    /// Joint acceleration, rad/s^2.
    AngularAcceleration,
}

/// (unit spelling, factor to SI) for each dimension. Spellings are matched exactly after
/// whitespace removal.
fn units_of(d: Dimension) -> &'static [(&'static str, f64)] {
    use Dimension::*;
    match d {
        Length => &[("m", 1.0), ("mm", 1e-3), ("cm", 1e-2)],
        Angle => &[
            ("rad", 1.0),
            ("deg", std::f64::consts::PI / 180.0),
            ("°", std::f64::consts::PI / 180.0),
        ],
        Speed => &[("m/s", 1.0), ("mm/s", 1e-3), ("cm/s", 1e-2)],
        Force => &[("N", 1.0), ("kN", 1e3)],
        Torque => &[("Nm", 1.0), ("N*m", 1.0), ("N.m", 1.0)],
        Stiffness => &[("N/m", 1.0), ("N/mm", 1e3)],
        AngularStiffness => &[("Nm/rad", 1.0), ("N*m/rad", 1.0), ("N.m/rad", 1.0)],
        Frequency => &[("Hz", 1.0), ("kHz", 1e3)],
        Time => &[("s", 1.0), ("ms", 1e-3)],
        Toughness => &[("N/m", 1.0), ("J/m^2", 1.0), ("J/m2", 1.0)],
        Pressure => &[("Pa", 1.0), ("kPa", 1e3), ("N/m^2", 1.0)],
        StiffnessPerLength => &[("N/m^2", 1.0), ("Pa", 1.0), ("kPa", 1e3), ("N/mm^2", 1e6)],
        SpeedPerForce => &[
            ("m/s/N", 1.0),
            ("(m/s)/N", 1.0),
            ("mm/s/N", 1e-3),
            ("(mm/s)/N", 1e-3),
        ],
        Rate => &[("1/s", 1.0), ("/s", 1.0)],
        AngularSpeed => &[("rad/s", 1.0), ("deg/s", std::f64::consts::PI / 180.0)],
        AngularAcceleration => &[("rad/s^2", 1.0), ("deg/s^2", std::f64::consts::PI / 180.0)],
    }
}

impl Dimension {
    /// Name used in messages and in the JSON Schema.
    pub fn name(self) -> &'static str {
        use Dimension::*;
        match self {
            Length => "length",
            Angle => "angle",
            Speed => "speed",
            Force => "force",
            Torque => "torque",
            Stiffness => "stiffness",
            AngularStiffness => "angular stiffness",
            Frequency => "frequency",
            Time => "time",
            Toughness => "toughness",
            Pressure => "pressure",
            StiffnessPerLength => "stiffness per length",
            SpeedPerForce => "speed per force",
            Rate => "rate",
            AngularSpeed => "angular speed",
            AngularAcceleration => "angular acceleration",
        }
    }

    /// The SI unit a plain number is read in.
    pub fn si_unit(self) -> &'static str {
        units_of(self).first().map(|u| u.0).unwrap_or("")
    }

    /// Every accepted unit spelling.
    pub fn unit_names(self) -> Vec<&'static str> {
        units_of(self).iter().map(|u| u.0).collect()
    }

    /// All dimensions (to find which one a misused unit belongs to).
    pub const ALL: [Dimension; 16] = [
        Dimension::Length,
        Dimension::Angle,
        Dimension::Speed,
        Dimension::Force,
        Dimension::Torque,
        Dimension::Stiffness,
        Dimension::AngularStiffness,
        Dimension::Frequency,
        Dimension::Time,
        Dimension::Toughness,
        Dimension::Pressure,
        Dimension::StiffnessPerLength,
        Dimension::SpeedPerForce,
        Dimension::Rate,
        Dimension::AngularSpeed,
        Dimension::AngularAcceleration,
    ];

    /// Regular expression (JSON Schema `pattern`) matching a string quantity of this dimension.
    pub fn pattern(self) -> String {
        let alts: Vec<String> = units_of(self).iter().map(|u| regex_escape(u.0)).collect();
        format!(
            r"^\s*[-+]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][-+]?[0-9]+)?\s*({})\s*$",
            alts.join("|")
        )
    }
}

fn regex_escape(s: &str) -> String {
    let mut out = String::new();
    for c in s.chars() {
        if "\\.+*?()|[]{}^$".contains(c) {
            out.push('\\');
        }
        out.push(c);
    }
    out
}

/// Why a quantity could not be read.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum UnitError {
    #[error("`{0}` is not a number followed by a unit")]
    Malformed(String),
    #[error("`{0}` is a string without a unit")]
    MissingUnit(String),
    #[error("the value is not finite (NaN or infinity)")]
    NotFinite,
    #[error("unit `{unit}` is a unit of {found}, this field is a {expected}")]
    WrongDimension {
        unit: String,
        found: &'static str,
        expected: &'static str,
    },
    #[error("unknown unit `{0}`")]
    UnknownUnit(String),
}

/// `"<number> <unit>"` split where the number ends (`"16N"` -> (`"16"`, `"N"`), `"10 (mm/s)/N"`
/// -> (`"10"`, `" (mm/s)/N"`)); the text is trimmed first, the parts are not.
pub fn split_number(text: &str) -> (&str, &str) {
    let t = text.trim();
    let split = t
        .char_indices()
        .find(|(i, c)| {
            !(c.is_ascii_digit()
                || *c == '.'
                || ((*c == '-' || *c == '+') && (*i == 0 || t[..*i].ends_with(['e', 'E'])))
                || ((*c == 'e' || *c == 'E')
                    && *i > 0
                    && t[i + 1..]
                        .starts_with(|n: char| n.is_ascii_digit() || n == '-' || n == '+')))
        })
        .map(|(i, _)| i)
        .unwrap_or(t.len());
    t.split_at(split)
}

/// Parse `"<number> <unit>"` into SI for dimension `d` (the unit is required: a bare number is
/// written as a YAML number, not a string).
pub fn parse(text: &str, d: Dimension) -> Result<f64, UnitError> {
    let (num, unit) = split_number(text);
    let value: f64 = num
        .trim()
        .parse()
        .map_err(|_| UnitError::Malformed(text.to_string()))?;
    if !value.is_finite() {
        return Err(UnitError::NotFinite);
    }
    let unit: String = unit.chars().filter(|c| !c.is_whitespace()).collect();
    if unit.is_empty() {
        return Err(UnitError::MissingUnit(text.to_string()));
    }
    if let Some((_, f)) = units_of(d).iter().find(|(u, _)| *u == unit) {
        let v = value * f;
        return if v.is_finite() {
            Ok(v)
        } else {
            Err(UnitError::NotFinite)
        };
    }
    for other in Dimension::ALL {
        if units_of(other).iter().any(|(u, _)| *u == unit) {
            return Err(UnitError::WrongDimension {
                unit,
                found: other.name(),
                expected: d.name(),
            });
        }
    }
    Err(UnitError::UnknownUnit(unit))
}

/// SI value of one `unit` of dimension `d` (`factor(Speed, "mm/s") == Some(1e-3)`); `None` for a
/// unit the dimension does not accept.
pub fn factor(d: Dimension, unit: &str) -> Option<f64> {
    let unit: String = unit.chars().filter(|c| !c.is_whitespace()).collect();
    units_of(d)
        .iter()
        .find(|(u, _)| *u == unit)
        .map(|(_, f)| *f)
}

/// Help text listing the accepted units of `d`.
pub fn help_for(d: Dimension) -> String {
    format!(
        "{} {}: a number in {} or a string like \"1.5 {}\"; units: {}",
        if d.name().starts_with(['a', 'e', 'i', 'o', 'u']) {
            "an"
        } else {
            "a"
        },
        d.name(),
        d.si_unit(),
        units_of(d).get(1).map(|u| u.0).unwrap_or(d.si_unit()),
        d.unit_names().join(", ")
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn converts_to_si() {
        assert_eq!(parse("200 mm", Dimension::Length), Ok(0.2));
        assert_eq!(parse("20cm", Dimension::Length), Ok(0.2));
        assert_eq!(
            parse("0.5", Dimension::Length),
            Err(UnitError::MissingUnit("0.5".into()))
        );
        let d = parse("20 deg", Dimension::Angle).unwrap_or(f64::NAN);
        assert!((d - 20.0 * std::f64::consts::PI / 180.0).abs() < 1e-15);
        assert_eq!(parse("10 mm/s", Dimension::Speed), Ok(0.01));
        assert_eq!(parse("2 N/mm", Dimension::Stiffness), Ok(2000.0));
        assert_eq!(parse("1e-3 m/s/N", Dimension::SpeedPerForce), Ok(1e-3));
        assert_eq!(parse("-1.5e1 N", Dimension::Force), Ok(-15.0));
        assert_eq!(parse("3 N*m", Dimension::Torque), Ok(3.0));
        assert_eq!(parse("2 ms", Dimension::Time), Ok(0.002));
        assert_eq!(parse("200 J/m^2", Dimension::Toughness), Ok(200.0));
    }

    proptest::proptest! {
        /// Any finite value written with a unit reads back as value x factor.
        #[test]
        fn round_trips_any_value(x in -1e6f64..1e6) {
            let mm = parse(&format!("{x} mm"), Dimension::Length);
            proptest::prop_assert!(mm.is_ok_and(|v| (v - x * 1e-3).abs() <= 1e-15 * x.abs().max(1.0)));
            let deg = parse(&format!("{x:e}deg"), Dimension::Angle);
            proptest::prop_assert!(deg.is_ok_and(|v| (v - x.to_radians()).abs() <= 1e-12 * x.abs().max(1.0)));
        }
    }

    #[test]
    fn factors_are_the_parse_of_one_unit() {
        assert_eq!(factor(Dimension::Speed, "mm/s"), Some(1e-3));
        assert_eq!(
            factor(Dimension::Torque, "N m"),
            Some(1.0),
            "spaces ignored, as parse does"
        );
        assert_eq!(factor(Dimension::Torque, "N"), None);
        assert_eq!(factor(Dimension::Torque, "N*m"), Some(1.0));
        assert_eq!(factor(Dimension::Length, "deg"), None);
        for d in Dimension::ALL {
            for u in d.unit_names() {
                assert_eq!(parse(&format!("1 {u}"), d).ok(), factor(d, u), "{u}");
            }
        }
    }

    #[test]
    fn schema_pattern_names_every_unit() {
        for d in Dimension::ALL {
            let p = d.pattern();
            for u in d.unit_names() {
                assert!(p.contains(&regex_escape(u)), "{p} lacks {u}");
            }
        }
    }

    #[test]
    fn rejects_wrong_and_unknown_units() {
        assert_eq!(
            parse("20 deg", Dimension::Length),
            Err(UnitError::WrongDimension {
                unit: "deg".into(),
                found: "angle",
                expected: "length"
            })
        );
        assert_eq!(
            parse("3 furlongs", Dimension::Length),
            Err(UnitError::UnknownUnit("furlongs".into()))
        );
        assert!(matches!(
            parse("mm", Dimension::Length),
            Err(UnitError::Malformed(_))
        ));
        assert!(matches!(
            parse("1..2 mm", Dimension::Length),
            Err(UnitError::Malformed(_))
        ));
        assert_eq!(
            parse("1e400 mm", Dimension::Length),
            Err(UnitError::NotFinite)
        );
        assert!(parse("NaN mm", Dimension::Length).is_err());
        assert!(parse("inf", Dimension::Length).is_err());
    }
}
