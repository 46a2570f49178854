#[test]
fn dbg() {
    use twinchange::pose::preprocess::{crop, resize_pad};
    let img =
        twinchange::pose::views::load_rgb(std::path::Path::new("/work/shared/data/images/bus.jpg"))
            .unwrap();
    let b: Vec<f64> = std::fs::read_to_string("/tmp/box.txt")
        .unwrap()
        .trim()
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    let c = crop(&img, [b[0], b[1], b[2], b[3]]).unwrap();
    c.save("/tmp/ours_crop.png").unwrap();
    resize_pad(&c, 224)
        .unwrap()
        .save("/tmp/ours_rp.png")
        .unwrap();
}
