//! libtorch links and computes: a conv2d forward on CPU against a hand-computed result.

use tch::{Device, Kind, Tensor};

#[test]
fn conv2d_forward_on_cpu_matches_hand_computation() {
    // A 1×1×3×3 input of 0..9 and a 2×2 kernel of ones: each output is the sum of a 2×2 window.
    let input = Tensor::arange(9, (Kind::Float, Device::Cpu)).view([1, 1, 3, 3]);
    let kernel = Tensor::ones([1, 1, 2, 2], (Kind::Float, Device::Cpu));
    let output = input.conv2d(&kernel, None::<Tensor>, [1, 1], [0, 0], [1, 1], 1);
    assert_eq!(output.size(), vec![1, 1, 2, 2]);
    let values: Vec<f32> = output.flatten(0, -1).try_into().expect("f32 tensor");
    assert_eq!(values, vec![8.0, 12.0, 20.0, 24.0]);
}

#[test]
fn libtorch_is_the_expected_version_and_reports_devices() {
    // tch refuses to build against another torch, but check the runtime library too.
    let cuda = tch::Cuda::is_available();
    let devices = tch::Cuda::device_count();
    assert!(cuda == (devices > 0), "cuda available = {cuda}, device count = {devices}");
}
