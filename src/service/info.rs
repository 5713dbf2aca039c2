//! What this server runs: its version, the networks it loaded (or why not), and what `auto`
//! resolves to. Served at `GET /v1/info` and by the `GetInfo` RPC, so that an integrator can
//! tell from the outside which method a request will get, whatever way the binary was started.

use serde::Serialize;
use utoipa::ToSchema;

use crate::pipeline::{Loaded, Method, resolve};

/// One shipped network as this server sees it.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct NetworkInfo {
    /// `focusing` or `matching`.
    pub name: String,
    pub loaded: bool,
    /// The weights' id (content hash), stored with the model features they produce.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub id: Option<String>,
    /// The folder it was looked for in.
    pub dir: String,
    /// Why it is not loaded (or `not needed`: no served method uses it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// The server's answer to `GET /v1/info`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct ServerInfo {
    /// The focusreg version (Cargo package version).
    pub version: String,
    pub networks: Vec<NetworkInfo>,
    /// What a request for `auto` (the default) runs on this server.
    #[schema(value_type = String)]
    pub auto_method: Method,
    /// The methods a request may name.
    #[schema(value_type = Vec<String>)]
    pub methods: Vec<Method>,
    /// The ONNX Runtime library in use, or why none could be loaded.
    pub onnx_runtime: String,
}

impl ServerInfo {
    pub fn new(networks: Vec<NetworkInfo>, onnx_runtime: String) -> Self {
        let loaded = loaded_of(&networks);
        let auto_method = resolve(Method::Auto, loaded).expect("auto always resolves").method;
        let methods = Method::PRODUCT.into_iter().filter(|m| resolve(*m, loaded).is_ok()).collect();
        Self { version: env!("CARGO_PKG_VERSION").to_string(), networks, auto_method, methods, onnx_runtime }
    }

    /// The networks loaded, as the pipeline's resolution needs them.
    pub fn loaded(&self) -> Loaded {
        loaded_of(&self.networks)
    }
}

fn loaded_of(networks: &[NetworkInfo]) -> Loaded {
    let has = |name: &str| networks.iter().any(|n| n.name == name && n.loaded);
    Loaded { focus: has("focusing"), matching: has("matching") }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn net(name: &str, loaded: bool) -> NetworkInfo {
        NetworkInfo { name: name.into(), loaded, id: None, dir: "models".into(), error: None }
    }

    #[test]
    fn auto_and_the_methods_follow_the_loaded_networks() {
        let with = ServerInfo::new(vec![net("focusing", true), net("matching", false)], "lib".into());
        assert_eq!(with.auto_method, Method::Cascade);
        assert_eq!(with.methods, vec![Method::Auto, Method::Geometric, Method::Cascade]);
        let without = ServerInfo::new(vec![net("focusing", false)], "missing".into());
        assert_eq!(without.auto_method, Method::Geometric);
        assert_eq!(without.methods, vec![Method::Auto, Method::Geometric]);
        assert_eq!(without.loaded(), Loaded::default());
    }
}
