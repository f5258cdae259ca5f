//! Compiles `proto/fidvr.proto` with protox (a protobuf compiler in Rust), so building needs no
//! `protoc` on the machine.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto/fidvr.proto");
    let fds = protox::compile(["proto/fidvr.proto"], ["proto"])?;
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        // One buffer for every worker's fetch: the version is encoded once, not cloned and
        // re-encoded per worker (tonic still copies it into each reply's frames).
        .bytes(".fidvr.v1.EncodedVersion.version_data")
        .compile_fds(fds)?;
    Ok(())
}
