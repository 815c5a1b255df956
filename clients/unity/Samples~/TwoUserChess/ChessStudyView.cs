// The sample "Two-User Chess": what one user's scene shows of the other user and of the end of the
// session, beside a HartAdapter (its README: the study's set-up step by step; docs/unity.md).
//
// - The partner's virtual hand: `state` carries every user's hands, refreshed at up to 30 Hz while
//   hands move; the adapter eases them to the frame rate (TryGetVirtualHand) and moves the piece
//   the partner carries with that hand. This script puts a hand model there, hidden while the
//   partner is not connected.
// - The end: on session_done (HartAdapter.SessionDone) it shows a "session over" panel and writes
//   the server's figures into a TextMesh.
using System.Globalization;
using System.Text;
using Pihr.Components;
using UnityEngine;

namespace Pihr.Samples.TwoUserChess
{
    [AddComponentMenu("pihr/Samples/Chess Study View")]
    [DefaultExecutionOrder(10001)]  // after the HartAdapter (10000): this frame's hands
    public sealed class ChessStudyView : MonoBehaviour
    {
        [Tooltip("This PC's user's HartAdapter")]
        public HartAdapter adapter;
        [Tooltip("The partner's user id; empty: the other user of the state (the chess scene has u1 and u2)")]
        public string partner = "";
        [Tooltip("A hand model placed at the partner's virtual hand (hidden while the partner is not connected)")]
        public GameObject partnerHand;
        [Tooltip("Shown once the session is over (hidden until then)")]
        public GameObject sessionOverPanel;
        [Tooltip("Optional: the session's figures, written when it is over")]
        public TextMesh summaryText;

        /// <summary>The partner's id this frame (null while there is no state yet).</summary>
        public string Partner { get; private set; }

        private void OnEnable()
        {
            if (adapter != null)
                adapter.SessionDone += OnSessionDone;
            if (sessionOverPanel != null)
                sessionOverPanel.SetActive(adapter != null && adapter.Done != null);
        }

        private void OnDisable()
        {
            if (adapter != null)
                adapter.SessionDone -= OnSessionDone;
        }

        private void LateUpdate()
        {
            if (adapter == null)
                return;
            Partner = FindPartner();
            if (partnerHand == null)
                return;
            Vector3 hand = Vector3.zero;
            bool shown = Partner != null && adapter.IsConnected(Partner) && adapter.TryGetVirtualHand(Partner, out hand);
            if (shown)
                partnerHand.transform.position = hand;
            if (partnerHand.activeSelf != shown)
                partnerHand.SetActive(shown);
        }

        private string FindPartner()
        {
            if (!string.IsNullOrEmpty(partner))
                return partner;
            Client client = adapter.Client;
            if (client == null || client.State == null)
                return null;
            foreach (string uid in client.State.Users.Keys)
                if (uid != adapter.user)
                    return uid;
            return null;
        }

        private void OnSessionDone(SessionDoneMessage done)
        {
            if (sessionOverPanel != null)
                sessionOverPanel.SetActive(true);
            if (summaryText != null)
                summaryText.text = Summary(done);
        }

        /// <summary>The figures of a session_done as a few lines of text (no UnityEngine: also for a log).</summary>
        public static string Summary(SessionDoneMessage done)
        {
            var text = new StringBuilder("Session over");
            if (!string.IsNullOrEmpty(done.Participant))
                text.Append(" (").Append(done.Participant).Append(')');
            text.Append('\n').AppendFormat(CultureInfo.InvariantCulture, "{0:F1} s, reset rate {1:F3}",
                                           done.CompletionTimeS, done.ResetRate);
            var users = new System.Collections.Generic.List<string>(done.Users.Keys);
            users.Sort(System.StringComparer.Ordinal);
            foreach (string uid in users)
            {
                UserFigures f = done.Users[uid];
                text.Append('\n').AppendFormat(CultureInfo.InvariantCulture,
                                               "{0}: {1} moves, {2} resets in {3} redirections, hand {4:F2} m",
                                               uid, f.Moves, f.Resets, f.Redirections, f.HandDistanceM);
            }
            return text.ToString();
        }
    }
}
