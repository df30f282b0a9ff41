//! The single place that says which tenant a request acts for: the tenant of the request's
//! API key, as `middleware::guard` resolved it. Every store query takes the tenant this
//! extractor yields, so another tenant's resource is simply not found (404).

use axum::extract::FromRequestParts;
use axum::http::request::Parts;

use super::error::ApiError;
use crate::service::auth::Principal;

/// The tenant a request acts for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Tenant(pub String);

impl Tenant {
    /// The tenant of the keyless loopback mode (no key exists and none is required).
    pub const DEFAULT: &'static str = "default";

    pub fn id(&self) -> &str {
        &self.0
    }
}

impl<S: Send + Sync> FromRequestParts<S> for Tenant {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> Result<Self, Self::Rejection> {
        // Fails closed: a route that did not pass through the guard has no principal, and is
        // refused rather than served as some default tenant.
        parts
            .extensions
            .get::<Principal>()
            .map(|p| Tenant(p.tenant.clone()))
            .ok_or_else(|| ApiError::Unauthorized("an API key is required".into()))
    }
}
