//! Without its library, ONNX Runtime fails at once with a message saying what to do (this test
//! binary holds only this test: it changes the process environment).

#[test]
fn a_missing_library_is_a_clear_error_not_a_hang() {
    // SAFETY: the only test in this binary, so no other thread reads the environment.
    unsafe { std::env::set_var("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so") };
    let e = touchdown::predict::onnx::environment()
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("/nonexistent/libonnxruntime.so") && e.contains("ORT_DYLIB_PATH"),
        "{e}"
    );
    let port = touchdown::predict::onnx::Port {
        name: "obs",
        dims: &[None],
    };
    let e = touchdown::predict::onnx::Model::open(std::path::Path::new("x.onnx"), &[port], &[], 1)
        .unwrap_err();
    assert!(e.to_string().contains("not found"), "{e}");
}
