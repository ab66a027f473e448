"""Writers of phone depth photos for the tests, following the specs (not fab's reader).

- GDepth (Google "depthmap metadata"): GDepth:Format/Near/Far/Mime in the standard XMP packet,
  GDepth:Data (and GImage:Data) in extended XMP (Adobe XMP part 3): xmpNote:HasExtendedXMP holds the
  GUID = MD5 of the extended packet as 32 upper-case hex digits; each APP1 chunk carries the
  namespace, the GUID, the full length and the chunk offset (big-endian 32-bit), then the bytes.
- Dynamic Depth 1.0: Device:Container/Container:Directory with Container:Item (Item:Mime,
  Item:Length, Item:Padding, Item:DataURI) and Device:Cameras/Device:Camera/Camera:DepthMap with
  DepthMap:Format/Near/Far/Units/MeasureType/DepthURI/ConfidenceURI; the items are appended after the
  primary JPEG in directory order, each followed by its padding. The GContainer variant uses the
  1.0/container namespaces with Item:Semantic and GDepth's Format/Near/Far.
"""

from __future__ import annotations

import base64

import cv2
import numpy as np

from fab.depth import jpeg
from fab.depth.phone import distance_to_range

RDF = "http://www.w3.org/1999/02/22-rdf-syntax-ns#"


def quantise(distance_m, fmt, near, far, bits):
    full = (1 << bits) - 1
    dn = np.clip(distance_to_range(distance_m, fmt, near, far), 0, 1)
    return np.round(dn * full).astype(np.uint16 if bits == 16 else np.uint8)


def png(array) -> bytes:
    ok, buf = cv2.imencode(".png", array)
    assert ok
    return buf.tobytes()


def primary_jpeg(image_bgr, quality=92) -> bytes:
    ok, buf = cv2.imencode(".jpg", image_bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return buf.tobytes()


def xmpmeta(description_attrs: str, body: str = "", namespaces: str = "") -> bytes:
    return (
        '<?xpacket begin="\ufeff" id="W5M0MpCehiHzreSzNTczkc9d"?>'
        '<x:xmpmeta xmlns:x="adobe:ns:meta/">'
        f'<rdf:RDF xmlns:rdf="{RDF}">'
        f'<rdf:Description rdf:about="" {namespaces} {description_attrs}>{body}</rdf:Description>'
        "</rdf:RDF></x:xmpmeta>"
        '<?xpacket end="w"?>'
    ).encode("utf-8")


def gdepth_jpeg(image_bgr, distance_m, fmt="RangeInverse", near=0.5, far=8.0, bits=16,
                include_original=True, confidence=None) -> tuple[bytes, int]:
    """A Lens Blur style JPEG; returns (file bytes, number of extended-XMP segments)."""
    stored = quantise(distance_m, fmt, near, far, bits)
    data_attrs = f'GDepth:Data="{base64.b64encode(png(stored)).decode()}"'
    if include_original:
        data_attrs += f' GImage:Data="{base64.b64encode(primary_jpeg(image_bgr, 95)).decode()}"'
    if confidence is not None:
        data_attrs += f' GDepth:Confidence="{base64.b64encode(png(np.round(confidence * 255).astype(np.uint8))).decode()}"'
    ns = ('xmlns:GDepth="http://ns.google.com/photos/1.0/depthmap/" '
          'xmlns:GImage="http://ns.google.com/photos/1.0/image/" xmlns:xmpNote="http://ns.adobe.com/xmp/note/"')
    extended = xmpmeta(data_attrs, namespaces=ns).split(b"?>", 1)[1].rsplit(b"<?xpacket", 1)[0]
    guid, ext_segments = jpeg.extended_xmp_segments(extended)
    conf_attrs = ' GDepth:ConfidenceMime="image/png"' if confidence is not None else ""
    standard = xmpmeta(
        f'GDepth:Format="{fmt}" GDepth:Near="{near}" GDepth:Far="{far}" GDepth:Mime="image/png" '
        f'GDepth:Units="m" GDepth:MeasureType="OpticalAxis"{conf_attrs} GImage:Mime="image/jpeg" '
        f'xmpNote:HasExtendedXMP="{guid}"',
        namespaces=ns,
    )
    head = jpeg.segment(0xE1, jpeg.XMP_HEADER + standard) + b"".join(ext_segments)
    # A blurred primary, as Lens Blur writes it: the original lives in GImage:Data.
    blurred = cv2.GaussianBlur(image_bgr, (9, 9), 3) if include_original else image_bgr
    return jpeg.insert_after_soi(primary_jpeg(blurred), head), len(ext_segments)


def dynamic_depth_jpeg(image_bgr, distance_m, fmt="RangeLinear", near=0.3, far=5.0, bits=16,
                       padding=7, confidence=None, gcontainer=False, image_item=False) -> bytes:
    """An Android Dynamic Depth 1.0 JPEG (or its GContainer variant)."""
    depth_item = png(quantise(distance_m, fmt, near, far, bits))
    items = [("image/jpeg", None, "primary_image", "Primary"), ("image/png", depth_item, "android/depthmap", "Depth")]
    if confidence is not None:
        items.append(("image/png", png(np.round(confidence * 255).astype(np.uint8)), "android/confidencemap", "Confidence"))
    image_uri = "primary_image"
    if image_item:  # the photo as taken is an item; the primary is an edited (here: blurred) version
        items.append(("image/jpeg", primary_jpeg(image_bgr, 95), "android/mainimage", "Image"))
        image_uri = "android/mainimage"
        image_bgr = cv2.GaussianBlur(image_bgr, (9, 9), 3)
    if gcontainer:
        ns = ('xmlns:Container="http://ns.google.com/photos/1.0/container/" '
              'xmlns:Item="http://ns.google.com/photos/1.0/container/item/" '
              'xmlns:GDepth="http://ns.google.com/photos/1.0/depthmap/"')
        lis = "".join(
            f'<rdf:li rdf:parseType="Resource"><Container:Item Item:Mime="{mime}" Item:Semantic="{sem}" '
            f'Item:Length="{0 if blob is None else len(blob)}" Item:Padding="{0 if blob is None else padding}"/></rdf:li>'
            for mime, blob, _, sem in items
        )
        body = f"<Container:Directory><rdf:Seq>{lis}</rdf:Seq></Container:Directory>"
        attrs = f'GDepth:Format="{fmt}" GDepth:Near="{near}" GDepth:Far="{far}" GDepth:Mime="image/png"'
    else:
        dd = "http://ns.google.com/photos/dd/1.0/"
        ns = " ".join(f'xmlns:{p}="{dd}{p.lower()}/"' for p in ("Device", "Container", "Item", "Camera", "DepthMap", "Image"))
        lis = "".join(
            f'<rdf:li rdf:parseType="Resource"><Container:Item Item:Mime="{mime}"'
            + ("" if blob is None else f' Item:Length="{len(blob)}" Item:Padding="{padding}"')
            + f' Item:DataURI="{uri}"/></rdf:li>'
            for mime, blob, uri, _ in items
        )
        conf = ' DepthMap:ConfidenceURI="android/confidencemap"' if confidence is not None else ""
        body = (
            "<Device:Profiles><rdf:Seq><rdf:li rdf:parseType=\"Resource\"><Device:Profile Profile:Type=\"DepthPhoto\" "
            'xmlns:Profile="http://ns.google.com/photos/dd/1.0/profile/" Profile:CameraIndices="0"/></rdf:li></rdf:Seq></Device:Profiles>'
            "<Device:Cameras><rdf:Seq><rdf:li rdf:parseType=\"Resource\"><Device:Camera Camera:Trait=\"Physical\">"
            f'<Camera:DepthMap DepthMap:ItemSemantic="Depth" DepthMap:Format="{fmt}" DepthMap:Near="{near}" '
            f'DepthMap:Far="{far}" DepthMap:Units="Meters" DepthMap:MeasureType="OpticalAxis" '
            f'DepthMap:DepthURI="android/depthmap"{conf}/>'
            f'<Camera:Image Image:ItemSemantic="Primary" Image:ItemURI="{image_uri}"/>'
            "</Device:Camera></rdf:li></rdf:Seq></Device:Cameras>"
            f"<Device:Container><Container:Directory><rdf:Seq>{lis}</rdf:Seq></Container:Directory></Device:Container>"
        )
        attrs = ""
    standard = xmpmeta(attrs, body, ns)
    primary = jpeg.insert_after_soi(primary_jpeg(image_bgr), jpeg.segment(0xE1, jpeg.XMP_HEADER + standard))
    tail = b"".join(blob + b"\x00" * padding for _, blob, _, _ in items if blob is not None)
    return primary + tail


def scene(h=120, w=160, seed=0):
    """A textured photo and a smooth distance field (m) with a near box in front."""
    rng = np.random.default_rng(seed)
    image = cv2.GaussianBlur(rng.integers(0, 255, (h, w, 3), dtype=np.uint8), (5, 5), 1)
    y, x = np.mgrid[0:h, 0:w]
    distance = 2.0 + 1.5 * x / w + 0.5 * np.sin(y / 9.0)
    distance[h // 4 : h // 2, w // 4 : w // 2] = 0.9
    return image, distance.astype(np.float64)
