use godeform_core::data::shapes::{Category, generate};
use godeform_core::render::camera::{Intrinsics, random_view};
use godeform_core::render::{FaceColors, Image, RenderOptions, mask_iou, part_color, render_mesh};
use godeform_core::rng::Rng;
use godeform_model::isolate::background_mask;

#[test]
fn the_background_mask_of_renders_is_their_own_mask() {
    // Renders of several shapes in part colours and in one grey: the mask found from the
    // background matches the rasteriser's coverage.
    let k = Intrinsics::from_fov(40.0, 96, 96).unwrap();
    let mut rng = Rng::new(4);
    for (i, category) in [
        Category::Chair,
        Category::Mug,
        Category::Airplane,
        Category::Lamp,
    ]
    .into_iter()
    .enumerate()
    {
        let shape = generate(category, i as u64).unwrap();
        let camera = random_view(&mut rng, 2.0, k).unwrap();
        let colors: Vec<[u8; 3]> = shape.face_parts.iter().map(|&p| part_color(p)).collect();
        for faces in [
            FaceColors::PerFace(&colors),
            FaceColors::Uniform([170, 170, 170]),
        ] {
            let r = render_mesh(&shape.mesh, faces, &camera, &RenderOptions::default()).unwrap();
            let found = background_mask(&r.rgb).unwrap();
            let iou = mask_iou(&found, &r.mask);
            assert!(iou > 0.97, "{category:?}: IoU {iou}");
        }
    }
}

#[test]
fn images_without_one_background_colour_are_refused() {
    let mut rng = Rng::new(1);
    let noise = Image {
        width: 32,
        height: 32,
        pixels: (0..32 * 32)
            .map(|_| [0, 1, 2].map(|_| rng.below(256) as u8))
            .collect(),
    };
    let err = background_mask(&noise).unwrap_err().to_string();
    assert!(
        err.contains("border is not one colour") && err.contains("mask"),
        "{err}"
    );
    let blank = Image::filled(16, 16, [255u8; 3]);
    let err = background_mask(&blank).unwrap_err().to_string();
    assert!(err.contains("nothing but its background"), "{err}");
    let empty: Image<[u8; 3]> = Image {
        width: 0,
        height: 0,
        pixels: Vec::new(),
    };
    assert!(background_mask(&empty).is_err());
    // A dark object on black is found as well as one on white.
    let mut dark = Image::filled(20, 20, [0u8; 3]);
    dark.pixels[10 * 20 + 10] = [200, 90, 40];
    let m = background_mask(&dark).unwrap();
    assert_eq!(m.pixels.iter().filter(|&&p| p).count(), 1);
}
