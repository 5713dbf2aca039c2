//! Which stages a registration runs, by name, and what a name means on a process given the
//! networks it loaded. One type for the CLI (clap), both APIs (`?method=`, gRPC
//! `RegisterOptions.method`) and the result files (serde), and one [`resolve`] that every
//! caller goes through, so `auto` means the same thing everywhere.
//!
//! The product offers [`Method::PRODUCT`]: `auto` (the default), `geometric` (any part, no
//! network) and the stages `auto` can resolve to. The other combinations are research
//! configurations measured in BENCHMARKS.md; only `focusreg bench --method NAME` runs them.

use std::fmt;
use std::str::FromStr;

/// A registration method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// The best measured stages this process has loaded (BENCHMARKS.md sections 10, 11):
    /// `cascade` with the focusing network, `geometric` without it.
    Auto,
    /// Point-pair focusing and point-pair matching: no network, works on any part at once.
    Geometric,
    /// The focusing network in round 1, point-pair voting on what it left; point-pair matching.
    Cascade,
    /// Research: the focusing network in every round; point-pair matching.
    Learned,
    /// Research: point-pair focusing; the dual-masking matching network.
    LearnedMatching,
    /// Research: the full learned 3DFMNet (both networks).
    LearnedFull,
    /// Research: point-pair focusing; point-pair matching on the instance-masked proposal.
    Masked,
    /// Research: the focusing network; point-pair matching on the instance-masked proposal.
    LearnedMasked,
}

/// The focusing stage of a request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FocusMethod {
    /// Point-pair center voting: needs no network, works on any model at once.
    #[default]
    Geometric,
    /// The 3DFMNet focusing network.
    Learned,
    /// The network in the first round, point-pair voting in the later ones. The network's
    /// centers are few and nearly all right, so the first round is cheap and precise; voting
    /// on the points it left finds the instances it missed.
    Cascade,
}

impl FocusMethod {
    /// The stage that runs in `round` (0-based).
    pub fn in_round(self, round: usize) -> FocusMethod {
        match self {
            FocusMethod::Cascade if round == 0 => FocusMethod::Learned,
            FocusMethod::Cascade => FocusMethod::Geometric,
            m => m,
        }
    }

    /// Whether some round runs the focusing network.
    pub fn uses_network(self) -> bool {
        matches!(self, FocusMethod::Learned | FocusMethod::Cascade)
    }
}

/// The matching stage of a request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MatchMethod {
    /// Point-pair voting inside the proposal.
    #[default]
    Geometric,
    /// The 3DFMNet dual-masking matching network.
    Learned,
    /// Point-pair matching on the proposal points the network's instance mask keeps.
    MaskedPairs,
}

impl MatchMethod {
    pub fn uses_network(self) -> bool {
        !matches!(self, MatchMethod::Geometric)
    }
}

/// The two stages a concrete method runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Stages {
    pub focus: FocusMethod,
    pub matching: MatchMethod,
}

/// The networks a process has loaded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Loaded {
    pub focus: bool,
    pub matching: bool,
}

/// What runs for a request: the concrete method (never `auto`) and its stages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Resolved {
    pub method: Method,
    pub stages: Stages,
}

/// A requested method needs a network this process did not load.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "method {method} needs learned {network}, which is not loaded here (see the start-up log); use auto or geometric"
)]
pub struct MissingNetwork {
    pub method: Method,
    /// `focusing` or `matching`.
    pub network: &'static str,
}

impl Method {
    /// What the service, its protocols and `focusreg register` offer.
    pub const PRODUCT: [Method; 3] = [Method::Auto, Method::Geometric, Method::Cascade];

    /// Every method, research configurations included (`focusreg bench`).
    pub const ALL: [Method; 8] = [
        Method::Auto,
        Method::Geometric,
        Method::Cascade,
        Method::Learned,
        Method::LearnedMatching,
        Method::LearnedFull,
        Method::Masked,
        Method::LearnedMasked,
    ];

    /// The name of the CLI, `?method=` and result files.
    pub fn name(self) -> &'static str {
        match self {
            Method::Auto => "auto",
            Method::Geometric => "geometric",
            Method::Cascade => "cascade",
            Method::Learned => "learned",
            Method::LearnedMatching => "learned-matching",
            Method::LearnedFull => "learned-full",
            Method::Masked => "masked",
            Method::LearnedMasked => "learned-masked",
        }
    }

    /// Whether the product (service, `register`) offers it.
    pub fn is_product(self) -> bool {
        Method::PRODUCT.contains(&self)
    }

    /// The stages of a concrete method; `None` for `auto`, which depends on what is loaded.
    pub fn stages(self) -> Option<Stages> {
        let s = |focus, matching| Some(Stages { focus, matching });
        match self {
            Method::Auto => None,
            Method::Geometric => s(FocusMethod::Geometric, MatchMethod::Geometric),
            Method::Cascade => s(FocusMethod::Cascade, MatchMethod::Geometric),
            Method::Learned => s(FocusMethod::Learned, MatchMethod::Geometric),
            Method::LearnedMatching => s(FocusMethod::Geometric, MatchMethod::Learned),
            Method::LearnedFull => s(FocusMethod::Learned, MatchMethod::Learned),
            Method::Masked => s(FocusMethod::Geometric, MatchMethod::MaskedPairs),
            Method::LearnedMasked => s(FocusMethod::Learned, MatchMethod::MaskedPairs),
        }
    }

    /// The networks a method needs.
    pub fn needs(self) -> Loaded {
        self.stages().map_or(Loaded::default(), |s| Loaded {
            focus: s.focus.uses_network(),
            matching: s.matching.uses_network(),
        })
    }
}

/// What `requested` runs on a process that loaded `loaded`. `auto` is the best measured
/// method whose networks are loaded; an explicit method whose network is missing is an error
/// (a caller asked for it by name and must not silently get something else).
pub fn resolve(requested: Method, loaded: Loaded) -> Result<Resolved, MissingNetwork> {
    let method = match requested {
        Method::Auto if loaded.focus => Method::Cascade,
        Method::Auto => Method::Geometric,
        m => m,
    };
    let needs = method.needs();
    if needs.focus && !loaded.focus {
        return Err(MissingNetwork { method, network: "focusing" });
    }
    if needs.matching && !loaded.matching {
        return Err(MissingNetwork { method, network: "matching" });
    }
    let stages = method.stages().expect("a concrete method has stages");
    Ok(Resolved { method, stages })
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An unknown method name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown method '{name}': use {}", names(&Method::PRODUCT))]
pub struct UnknownMethod {
    pub name: String,
}

/// `a, b or c`.
pub fn names(methods: &[Method]) -> String {
    let n: Vec<&str> = methods.iter().map(|m| m.name()).collect();
    match n.split_last() {
        Some((last, rest)) if !rest.is_empty() => format!("{} or {last}", rest.join(", ")),
        _ => n.join(""),
    }
}

impl FromStr for Method {
    type Err = UnknownMethod;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Method::ALL.into_iter().find(|m| m.name() == s).ok_or_else(|| UnknownMethod { name: s.to_string() })
    }
}

#[cfg(test)]
mod tests {
    use clap::ValueEnum;

    use super::*;

    #[test]
    fn names_parse_back_and_agree_with_clap_and_serde() {
        for m in Method::ALL {
            assert_eq!(m.name().parse::<Method>(), Ok(m));
            assert_eq!(m.to_possible_value().unwrap().get_name(), m.name(), "clap name of {m:?}");
            assert_eq!(serde_json::to_string(&m).unwrap(), format!("\"{}\"", m.name()));
        }
        assert_eq!(Method::value_variants().len(), Method::ALL.len());
        assert!("neural".parse::<Method>().is_err());
        assert_eq!(names(&Method::PRODUCT), "auto, geometric or cascade");
    }

    #[test]
    fn auto_is_the_cascade_with_the_network_and_geometric_without() {
        let both = Loaded { focus: true, matching: true };
        let none = Loaded::default();
        assert_eq!(resolve(Method::Auto, both).unwrap().method, Method::Cascade);
        assert_eq!(
            resolve(Method::Auto, Loaded { focus: true, matching: false }).unwrap().method,
            Method::Cascade
        );
        assert_eq!(resolve(Method::Auto, none).unwrap().method, Method::Geometric);
        // What auto resolves to is always a product method.
        for loaded in [both, none] {
            assert!(resolve(Method::Auto, loaded).unwrap().method.is_product());
        }
    }

    #[test]
    fn an_explicit_method_without_its_network_is_refused() {
        let only_focus = Loaded { focus: true, matching: false };
        assert_eq!(
            resolve(Method::LearnedFull, only_focus),
            Err(MissingNetwork { method: Method::LearnedFull, network: "matching" })
        );
        assert_eq!(resolve(Method::Cascade, Loaded::default()).unwrap_err().network, "focusing");
        assert!(resolve(Method::Geometric, Loaded::default()).is_ok());
        let r = resolve(Method::Masked, Loaded { focus: false, matching: true }).unwrap();
        assert_eq!(r.stages, Stages { focus: FocusMethod::Geometric, matching: MatchMethod::MaskedPairs });
    }

    #[test]
    fn the_cascade_runs_the_network_first_and_voting_after() {
        let rounds: Vec<FocusMethod> = (0..3).map(|r| FocusMethod::Cascade.in_round(r)).collect();
        assert_eq!(rounds, [FocusMethod::Learned, FocusMethod::Geometric, FocusMethod::Geometric]);
        for m in [FocusMethod::Learned, FocusMethod::Geometric] {
            assert!((0..3).all(|r| m.in_round(r) == m), "{m:?} changes between rounds");
        }
        assert!(FocusMethod::Cascade.uses_network() && !FocusMethod::Geometric.uses_network());
    }
}
