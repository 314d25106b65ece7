// shev-dash: what viser's page lacks for a driving rig, added to it when served (dashboard.py).
// - The arrow keys (and Home, End, PageUp, PageDown) drive the Accelerator pedal wherever the
//   focus is not on another control: the first press counts, no click on the slider first.
// - The dashboard draws no 3-D scene, so viser's "Software WebGL rendering detected" notice is
//   moot: it is closed when it shows (in its first 30 s), and nothing else is touched.
(() => {
  const PEDAL_KEYS = new Set(["ArrowUp", "ArrowDown", "ArrowLeft", "ArrowRight", "Home", "End", "PageUp", "PageDown"]);

  function acceleratorThumb() {
    const labels = [...document.querySelectorAll("label, p, span, div")].filter(
      (x) => x.childElementCount === 0 && x.textContent.trim() === "Accelerator");
    for (const label of labels) {
      for (let box = label.parentElement; box; box = box.parentElement) {
        const thumb = box.querySelector("[role=slider]");
        if (thumb) return thumb;
      }
    }
    return null;
  }

  document.addEventListener("keydown", (event) => {
    if (!PEDAL_KEYS.has(event.key) || event.altKey || event.ctrlKey || event.metaKey) return;
    const focused = document.activeElement;
    if (focused && focused !== document.body &&
        focused.closest("input, textarea, select, [role=slider], [role=tab], [role=listbox], [role=option], [contenteditable]")) return;
    const thumb = acceleratorThumb();
    if (!thumb || thumb.getAttribute("aria-disabled") === "true" || thumb.closest("[data-disabled]")) return;
    event.preventDefault();
    event.stopPropagation();
    thumb.focus();
    thumb.dispatchEvent(new KeyboardEvent("keydown", {key: event.key, code: event.code, bubbles: true, cancelable: true}));
  }, true);

  const notices = setInterval(() => {
    for (const notice of document.querySelectorAll(".mantine-Notification-root")) {
      if (notice.textContent.includes("Software WebGL rendering detected")) {
        notice.querySelector("button")?.click();
        clearInterval(notices);
      }
    }
  }, 250);
  setTimeout(() => clearInterval(notices), 30000);
})();
