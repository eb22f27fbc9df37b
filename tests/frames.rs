//! Frame loading (`io::image::load_rgb8`): PNG and JPEG, 8- and 16-bit, grey and colour, to
//! 8-bit RGB; an oversized header is refused before its pixels are allocated; bad files are
//! errors naming the file.

use std::path::Path;

use deepavo::io::image::load_rgb8;

fn png_with_header(path: &Path, width: u32, height: u32) {
    // A valid PNG signature and IHDR claiming `width` x `height`, with one short row of
    // data (a stored zlib block) where the pixels should be.
    fn chunk(kind: &[u8], data: &[u8]) -> Vec<u8> {
        let mut body = kind.to_vec();
        body.extend_from_slice(data);
        let mut out = (data.len() as u32).to_be_bytes().to_vec();
        out.extend_from_slice(&body);
        out.extend_from_slice(&crc32(&body).to_be_bytes());
        out
    }
    fn crc32(bytes: &[u8]) -> u32 {
        let mut crc = 0xffff_ffffu32;
        for &b in bytes {
            crc ^= u32::from(b);
            for _ in 0..8 {
                crc = if crc & 1 == 1 { (crc >> 1) ^ 0xedb8_8320 } else { crc >> 1 };
            }
        }
        !crc
    }
    let mut ihdr = width.to_be_bytes().to_vec();
    ihdr.extend_from_slice(&height.to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    png.extend(chunk(b"IHDR", &ihdr));
    let row = [0u8; 16];
    let mut idat = vec![0x78, 0x01, 0x01, 16, 0, !16, 0xff];
    idat.extend_from_slice(&row);
    let (mut a, mut b) = (1u32, 0u32);
    for &x in &row {
        a = (a + u32::from(x)) % 65521;
        b = (b + a) % 65521;
    }
    idat.extend_from_slice(&((b << 16) | a).to_be_bytes());
    png.extend(chunk(b"IDAT", &idat));
    png.extend(chunk(b"IEND", &[]));
    std::fs::write(path, png).unwrap();
}

#[test]
fn every_supported_layout_loads_as_8_bit_rgb() {
    let dir = tempfile::tempdir().unwrap();
    let grey16 = dir.path().join("grey16.png");
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(5, 3, |x, _| image::Luma([(x as u16) * 257 * 50]))
        .save(&grey16)
        .unwrap();
    let f = load_rgb8(&grey16).unwrap();
    assert_eq!((f.width, f.height, f.data.len()), (5, 3, 45));
    assert_eq!(&f.data[3..6], &[50, 50, 50]);
    let rgb = dir.path().join("rgb.jpg");
    image::RgbImage::from_fn(16, 8, |_, _| image::Rgb([200, 100, 50])).save(&rgb).unwrap();
    let f = load_rgb8(&rgb).unwrap();
    assert_eq!((f.width, f.height), (16, 8));
    assert!(f.data.chunks(3).all(|p| (p[0] as i32 - 200).abs() < 8 && (p[2] as i32 - 50).abs() < 8));
}

#[test]
fn an_oversized_or_broken_image_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let huge = dir.path().join("huge.png");
    png_with_header(&huge, 60000, 60000);
    let err = load_rgb8(&huge).unwrap_err().to_string();
    assert!(err.contains("huge.png") && err.contains("60000x60000") && err.contains("8192"), "{err}");
    // Within the bound but without its pixel data: a decode error, not a panic.
    let empty = dir.path().join("empty.png");
    png_with_header(&empty, 64, 32);
    let err = load_rgb8(&empty).unwrap_err().to_string();
    assert!(err.contains("empty.png") && err.contains("cannot decode"), "{err}");
    let junk = dir.path().join("junk.png");
    std::fs::write(&junk, b"not an image").unwrap();
    assert!(load_rgb8(&junk).unwrap_err().to_string().contains("junk.png"));
}
