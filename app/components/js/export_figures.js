
const fmt = cb_data.format;
const as_zip = Boolean(cb_data.zip);
const button = cb_obj;
const index = (cb_context != null && cb_context.index != null) ? cb_context.index : Bokeh.index;

const CRC_TABLE = new Uint32Array(256);
for (let n = 0; n < 256; n++) {
  let c = n;
  for (let k = 0; k < 8; k++) { c = (c & 1) ? (0xEDB88320 ^ (c >>> 1)) : (c >>> 1); }
  CRC_TABLE[n] = c >>> 0;
}
const crc32 = (bytes) => {
  let c = 0xFFFFFFFF;
  for (let i = 0; i < bytes.length; i++) { c = CRC_TABLE[(c ^ bytes[i]) & 0xFF] ^ (c >>> 8); }
  return (c ^ 0xFFFFFFFF) >>> 0;
};
// A zip archive with every entry stored (method 0): local headers, data, central directory.
const make_zip = (files) => {
  const enc = new TextEncoder();
  const now = new Date();
  const time = (now.getHours() << 11) | (now.getMinutes() << 5) | (now.getSeconds() >> 1);
  const date = ((now.getFullYear() - 1980) << 9) | ((now.getMonth() + 1) << 5) | now.getDate();
  const parts = [], central = [];
  let offset = 0;
  for (const {name, bytes} of files) {
    const fname = enc.encode(name);
    const crc = crc32(bytes);
    const local = new DataView(new ArrayBuffer(30));
    local.setUint32(0, 0x04034b50, true);
    local.setUint16(4, 20, true);
    local.setUint16(10, time, true);
    local.setUint16(12, date, true);
    local.setUint32(14, crc, true);
    local.setUint32(18, bytes.length, true);
    local.setUint32(22, bytes.length, true);
    local.setUint16(26, fname.length, true);
    parts.push(local, fname, bytes);
    const entry = new DataView(new ArrayBuffer(46));
    entry.setUint32(0, 0x02014b50, true);
    entry.setUint16(4, 20, true);
    entry.setUint16(6, 20, true);
    entry.setUint16(12, time, true);
    entry.setUint16(14, date, true);
    entry.setUint32(16, crc, true);
    entry.setUint32(20, bytes.length, true);
    entry.setUint32(24, bytes.length, true);
    entry.setUint16(28, fname.length, true);
    entry.setUint32(42, offset, true);
    central.push(entry, fname);
    offset += 30 + fname.length + bytes.length;
  }
  const size = central.reduce((s, p) => s + p.byteLength, 0);
  const end = new DataView(new ArrayBuffer(22));
  end.setUint32(0, 0x06054b50, true);
  end.setUint16(8, files.length, true);
  end.setUint16(10, files.length, true);
  end.setUint32(12, size, true);
  end.setUint32(16, offset, true);
  return new Blob([...parts, ...central, end], {type: "application/zip"});
};
const save = (blob, filename) => {
  const url = URL.createObjectURL(blob);
  const link = document.createElement("a");
  link.href = url;
  link.download = filename;
  link.style.display = "none";
  document.body.appendChild(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(url), 60000);
};
const pause = (ms) => new Promise((resolve) => setTimeout(resolve, ms));

return (async () => {
  const saved = [], skipped = [], files = [];
  button.disabled = true;
  status.text = `Exporting ${figures.length} figures as ${fmt.toUpperCase()} ...`;
  try {
    for (let k = 0; k < figures.length; k++) {
      const filename = `${stems[k]}.${fmt}`;
      const view = index.find_one(figures[k]);
      if (view == null || !(view.bbox.width > 0 && view.bbox.height > 0)) {
        skipped.push(filename);
        continue;
      }
      const blob = await view.export(fmt, hidpi).to_blob();
      if (as_zip) {
        files.push({name: filename, bytes: new Uint8Array(await blob.arrayBuffer())});
      } else {
        if (saved.length > 0) { await pause(250); }  // one download at a time
        save(blob, filename);
      }
      saved.push(filename);
    }
    let text;
    if (as_zip && files.length > 0) {
      const archive = `${zip_name}-${fmt}.zip`;
      save(make_zip(files), archive);
      text = `Saved ${saved.length} figures as ${fmt.toUpperCase()} in ${archive}.`;
    } else {
      text = `Saved ${saved.length} figures as ${fmt.toUpperCase()}` +
             (saved.length > 0 ? `: ${saved.join(", ")}.` : ".");
    }
    if (skipped.length > 0) {
      text += ` Not on screen, so not exported: ${skipped.join(", ")}.`;
    }
    status.text = text;
  } catch (err) {
    console.error(err);
    status.text = `Export failed after ${saved.length} figures: ${err}`;
  } finally {
    button.disabled = false;
  }
  return saved;
})();
