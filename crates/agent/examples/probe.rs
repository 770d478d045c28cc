fn main() {
    let t: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse().unwrap())
        .unwrap_or(1);
    iob_agent::set_threads(t);
    for (b, h, n) in [(128, 64, 1), (128, 64, 0)] {
        let r = iob_agent::bench_learner(
            b,
            h,
            4,
            n,
            5,
            tch::Device::Cpu,
            30,
            iob_agent::Precision::Fp32,
        )
        .unwrap();
        println!("{}", serde_json::to_string(&r).unwrap());
    }
}
