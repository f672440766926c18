
const text = box.value;
function done(ok) { button.label = ok ? 'Copied' : 'Select and copy (Ctrl+C)';
                    setTimeout(() => { button.label = 'Copy link'; }, 1500); }
if (navigator.clipboard && window.isSecureContext) {
  navigator.clipboard.writeText(text).then(() => done(true), () => done(false));
} else { done(false); }
