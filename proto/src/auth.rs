//! The client side of the bearer tokens: an interceptor that adds `authorization: Bearer ...`
//! to every request (the job API's and the worker API's tokens travel the same way).

use tonic::metadata::{Ascii, MetadataValue};

/// Adds the token, when there is one, to every request.
#[derive(Debug, Clone, Default)]
pub struct BearerToken(Option<MetadataValue<Ascii>>);

impl BearerToken {
    /// An interceptor for `token` (`None`: adds nothing).
    ///
    /// # Errors
    /// A token that cannot be an HTTP header value (not visible ASCII).
    pub fn new(token: Option<&str>) -> Result<BearerToken, String> {
        match token {
            None => Ok(BearerToken(None)),
            Some(t) => format!("Bearer {t}")
                .parse()
                .map(|v| BearerToken(Some(v)))
                .map_err(|_| "the token must be visible ASCII".to_string()),
        }
    }
}

impl tonic::service::Interceptor for BearerToken {
    fn call(&mut self, mut req: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(t) = &self.0 {
            req.metadata_mut().insert("authorization", t.clone());
        }
        Ok(req)
    }
}
