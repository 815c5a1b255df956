// Three-touch calibration of the table frame (needs UnityEngine). See docs/unity.md, "Calibration".
//
// Touch the physical table with the tracked point (a fingertip or controller tip) at the table
// frame's origin corner, then anywhere along its x edge (to the right), then anywhere along its
// y edge (away from you), calling CaptureCorner / CaptureXEdge / CaptureYEdge (from a button, a
// UnityEvent, or the component's context menu). Apply() then puts `tableOrigin` on the corner,
// +X along the x edge, +Z along the y edge (made square to +X), +Y up: the transform that
// HartAdapter converts through.
using UnityEngine;

namespace Pihr.Components
{
    [AddComponentMenu("pihr/Table Calibration")]
    public sealed class TableCalibration : MonoBehaviour
    {
        [Tooltip("The tracked point that touches the table (fingertip, controller tip)")]
        public Transform trackedPoint;
        [Tooltip("The transform to calibrate (HartAdapter.tableOrigin); keep its parents unscaled")]
        public Transform tableOrigin;
        [Tooltip("Apply as soon as the third point is captured")]
        public bool applyWhenComplete = true;

        private Vector3? _corner, _xEdge, _yEdge;

        [ContextMenu("Capture corner (table origin)")]
        public void CaptureCorner() { _corner = Sample(); }

        [ContextMenu("Capture a point on the x edge")]
        public void CaptureXEdge() { _xEdge = Sample(); }

        [ContextMenu("Capture a point on the y edge")]
        public void CaptureYEdge()
        {
            _yEdge = Sample();
            if (applyWhenComplete && _corner.HasValue && _xEdge.HasValue)
                Apply();
        }

        /// <summary>Puts <see cref="tableOrigin"/> on the captured corner and edges; false if a point is missing.</summary>
        [ContextMenu("Apply")]
        public bool Apply()
        {
            if (tableOrigin == null || !_corner.HasValue || !_xEdge.HasValue || !_yEdge.HasValue)
            {
                Debug.LogWarning("pihr calibration: capture the corner, an x-edge point and a y-edge point first");
                return false;
            }
            Vector3 c = _corner.Value;
            Vector3 right = (_xEdge.Value - c).normalized;
            Vector3 up = Vector3.Cross(_yEdge.Value - c, right).normalized;  // Unity: up = forward × right
            Vector3 forward = Vector3.Cross(right, up);                       // square to the x edge
            tableOrigin.SetPositionAndRotation(c, Quaternion.LookRotation(forward, up));
            if (Mathf.Abs(tableOrigin.lossyScale.x - 1f) > 1e-4f || Mathf.Abs(tableOrigin.lossyScale.y - 1f) > 1e-4f ||
                Mathf.Abs(tableOrigin.lossyScale.z - 1f) > 1e-4f)
                Debug.LogWarning("pihr calibration: the table origin is scaled; table coordinates would not be metres");
            Debug.Log("pihr calibration: table origin at " + c + ", x edge " + right + ", up " + up);
            return true;
        }

        private Vector3 Sample()
        {
            return trackedPoint != null ? trackedPoint.position : transform.position;
        }
    }
}
